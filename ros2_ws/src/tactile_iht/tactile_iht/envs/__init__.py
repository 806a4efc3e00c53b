"""Vectorized in-hand translation environments (CPU MuJoCo; a MuJoCo Warp stub)."""
