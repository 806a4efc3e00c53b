"""Vectorized in-hand translation environments (MuJoCo on CPU threads or on MuJoCo Warp)."""
