"""Output two of three: the live preview, the solution set on the controls'
channels as the lattice is edited (live)."""
