"""Feet: which bones are feet and legs, from the rest skeleton (legs); their
contacts in the captured motion and the legs' targets that keep them planted
through the warp (plants)."""
