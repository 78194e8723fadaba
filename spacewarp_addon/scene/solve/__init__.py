"""The warp solved: warped world matrices turned back into each control's
channels, parents first (warp), and checked between frames (between_frames)."""
