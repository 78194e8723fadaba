"""Output three of three: what the viewport, the panel and the batch's report
warn about (warnings: stretched, shrunk and folded cells, controls outside;
skate_risks: where feet will skate). Nothing is drawn here."""
