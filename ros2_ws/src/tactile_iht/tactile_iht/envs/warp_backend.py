"""GPU backend placeholder: MuJoCo Warp behind the IHTEnv interface.

Not implemented here: this machine has no GPU and `mujoco_warp` is not installed (it is not in
requirements.txt). The intended shape, for whoever has a GPU:

- one `mujoco_warp.put_model(model)` of the nominal scene with `nworld` worlds; per-world
  randomization through batched model fields (geom_size / body_mass / geom_friction /
  actuator_gainprm per world), or one scale bucket per launch;
- `mujoco_warp.step` 15 times per control step (the PD runs inside, as on CPU), object and pad
  poses gathered with `wp.to_torch`, then the same ObservationBuilder / reward_terms (ported to
  torch) and the same auto-reset semantics as IHTEnv;
- the skin model as one batched torch kernel over (worlds, points, taxels).

`make_env(cfg, backend="warp")` raises with these instructions until then; `backend="cpu"` is
the tested path.
"""
from __future__ import annotations

from .config import EnvConfig


class WarpUnavailable(RuntimeError):
    pass


def make_env(cfg: EnvConfig | None = None, backend: str = "cpu"):
    """IHTEnv for backend "cpu"; "warp" raises WarpUnavailable explaining what is missing."""
    if backend == "cpu":
        from .iht_env import IHTEnv
        return IHTEnv(cfg)
    if backend != "warp":
        raise ValueError(f"unknown backend {backend!r}; allowed: 'cpu', 'warp'")
    try:
        import mujoco_warp  # noqa: F401
    except ImportError:
        raise WarpUnavailable("the MuJoCo Warp backend needs `pip install mujoco-warp` (with warp-lang and a CUDA "
                              "GPU); it is not installed here. Use backend='cpu'.") from None
    raise WarpUnavailable("mujoco_warp imports, but the Warp environment is not implemented yet (see "
                          "tactile_iht/envs/warp_backend.py for the intended design). Use backend='cpu'.")
