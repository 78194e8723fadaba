"""Output one of three: the solution written into F-curves (curves), in the
source actions or on an NLA layer of its own (layer), with the sources kept for
Revert (sources) and the curves simplified (simplify)."""
