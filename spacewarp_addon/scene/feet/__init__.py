"""Feet: which bones are feet and legs, from the rest skeleton (legs), and
which can show foot skate (skate_bones); their contacts in the captured motion
and the legs' targets that keep them planted through the warp (plants)."""
