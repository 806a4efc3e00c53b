"""Configuration of the in-hand translation environment (defaults: the release's values, facts 1)."""
from __future__ import annotations

from dataclasses import asdict, dataclass, field

from ..sim.objects import get_object
from ..sim.scene import MAX_TILT_DEG
from ..tactile.skin import check_modality

BACKENDS = ("cpu", "warp")


@dataclass
class Box:
    """A minimal Gymnasium-style box space (gymnasium is not a dependency)."""

    low: float
    high: float
    shape: tuple[int, ...]
    dtype: str = "float32"

    def contains(self, x) -> bool:
        import numpy as np
        a = np.asarray(x)
        return a.shape == self.shape and bool(np.all(a >= self.low) and np.all(a <= self.high))


@dataclass
class RandomizationConfig:
    """The release's domain randomization (facts 1.3, 1.5). `enabled=False` = nominal physics."""

    enabled: bool = True
    """Master switch (evaluation on test objects turns the object ranges off)."""
    scale_jitter: float = 0.025
    """U(+-) added to the nominal list scale, per env at creation."""
    mass_range: tuple[float, float] = (0.10, 0.35)
    """Object mass, kg, per env at creation (training cylinder only)."""
    com_range: float = 0.01
    """Object COM offset U(+-) m per axis, per env at creation."""
    friction_range: tuple[float, float] = (0.3, 3.0)
    """One friction for every hand shape and the object, per env at creation."""
    kp_range: tuple[float, float] = (2.9, 3.1)
    """PD stiffness, N*m/rad, per env and joint at every reset."""
    kd_range: tuple[float, float] = (0.09, 0.11)
    """PD damping, N*m*s/rad, per env and joint at every reset."""
    joint_noise_bias: float = 0.01
    """Observed q = q + e + N(0, step): e ~ N(0, bias) per episode, rad."""
    joint_noise_step: float = 0.005
    """Per-step joint observation noise std, rad."""
    action_noise_bias: float = 0.01
    """Commanded target + e + N(0, step): e ~ N(0, bias) per episode, rad."""
    action_noise_step: float = 0.005
    """Per-control-step target noise std, rad (the release drew it per physics substep)."""
    push_scale: float = 2.0
    """Random object force N(0, 1) * mass * push_scale per axis, N."""
    push_prob: float = 0.25
    """Probability of a new force per application (two applications per control step)."""
    push_decay: float = 0.9
    """Force decay per push_decay_interval."""
    push_decay_interval: float = 0.08
    """s."""
    threshold_noise: float = 0.15
    """Tactile threshold noise +- fraction (per env, point, taxel, per reset)."""


@dataclass
class RewardConfig:
    """Reward scales (the paper's table; the release's yaml defaults differ, facts 1.9)."""

    iht: float = 700.0
    """x -||p - g||^2 (m^2)."""
    rotp: float = 500.0
    """x -((y_e1 - y_e2)^2 + (z_e1 - z_e2)^2): the object axis leaving the translation direction."""
    goal: float = 10.0
    """x [||p - g||^2 < goal_eps_sq]."""
    goal_eps_sq: float = 0.0001
    """m^2: within 1 cm of the goal. The release's 0.0005 (2.24 cm) is most of a 3-7 cm goal: a
    teacher trained with it moved 2.5 cm toward goals of 4.2 cm on average (0.63 M steps) and sat
    inside the bonus radius, where -700 d^2 costs only 0.28 per step against the +10 bonus."""
    drop: float = 1000.0
    """x clip(z_pad - drop_height, -1, 0)."""
    drop_height: float = -0.01
    """Object origin height in the pad frame below which r_drop is nonzero, m."""
    pose: float = -0.3
    """x sum_j (q_j - q_init,j)^2."""
    work: float = -2.0
    """x (sum_j |tau_j| |qdot_j|)^2."""
    torque: float = -0.1
    """x sum_j tau_j^2."""
    force: float = 50.0
    """x -min(var over the 4 fingers of |sum of the finger's joint torques| / (4 * 0.7 N*m), 1):
    normalized units (the release used raw forces, which would swamp every other term). The paper
    says 500; measured here (docs/training.md), 500 makes the term -21 per step at the cached grasp,
    five times the task term, and in all four runs with 500 the policy released the grasp (sum of
    tau^2 0.6-1.2 -> 0.01-0.05 N^2m^2 within 0.1 M steps; 0.1-0.35 with 50 or 0); 50 keeps it
    below the task term."""
    drop_terminal: float = -500.0
    """Once, on a drop (rl_feasibility: without it all-negative steps pay the agent to drop)."""
    overshoot: float = -300.0
    """x max(displacement - goal displacement, 0), m: not in the paper. The paper's -700 d^2 costs
    0.28 per step at 2 cm past the goal while the +10 goal bonus still pays there, so nothing held
    the object at the goal (policy_audit: 11 of 14 goals >= 6 cm overshot and dropped); at -300, 2 cm
    past costs 6 per step."""
    speed: float = -100.0
    """x max(|v_object| - speed_max, 0), m/s: not in the paper (Penspin's over-speed penalty is the
    model). The shipped teacher pushed in 10-16 cm/s bursts; 10 cm/s now costs 8 per step."""
    speed_max: float = 0.02
    """m/s: object speed free of r_speed. The paper's real-robot averages are 0.03-0.33 cm/s over
    120 s; the simulated gait moves in strokes, so the bound sits ~6x above the fastest average."""


@dataclass
class EnvConfig:
    """One vectorized environment."""

    num_envs: int = 64
    """Parallel worlds."""
    object: str = "cylinder_train"
    """Object name (tactile_iht.sim.objects)."""
    tilt_deg: float = 0.0
    """Hand tilt, deg; positive = the translation direction uphill."""
    episode_steps: int = 400
    """Control steps per episode (20 s at 20 Hz)."""
    modality: str = "s3_axis"
    """Tactile modality of the skin model."""
    tactile: bool = True
    """Compute the skin model (stage 2 and evaluation); the teacher does not need it."""
    long_history: int = 0
    """Student long-context rows in obs["proprio_hist"/"tactile_hist"] before the recent 30 (PolicySpec)."""
    long_stride: int = 1
    """Control steps between long-context rows."""
    n_points: int = 500
    """Object surface points for the skin model."""
    goal_range: tuple[float, float] = (0.03, 0.10)
    """Goal displacement along pad x from the episode's start ~ U(range), m (the release drew an
    absolute x ~ U(0.03, 0.10), which put 74 % of goals past the pad edge), capped by goal_max_x."""
    goal_max_x: float = 0.04
    """m: a goal never moves the object's centre of mass past this pad x, so the object stays
    supported by the pad (its edge is at 4.82 cm)."""
    drop_z: float = -0.04
    """Terminate when the object origin is this far below the pad surface, m."""
    max_offaxis: float = 0.10
    """Terminate when the object origin is this far from the pad centre line (pad y), m."""
    max_x: float = 0.20
    """Terminate when the object origin is this far along pad x, m."""
    stagger_start: bool = False
    """On reset(), start each env's first episode at a random step in [0, episode_steps), so that
    time-outs are spread over the run instead of arriving for every env at once (training only:
    the first episodes are shorter)."""
    capsules: bool = True
    """Collide the object's cylinders as capsules of the same radius and total length: MuJoCo's
    capsule contacts are analytic, the cylinder's are not (measured: narrow phase 5-15x, a physics
    step ~2x faster here). The rounded ends change little for an object lying on its side."""
    nthread: int = 2
    """Worker threads for stepping and the skin model (backend "cpu")."""
    backend: str = "cpu"
    """"cpu": MuJoCo on CPU threads (sim.batch.BatchSim); "warp": MuJoCo Warp, every env one world
    of one device model (sim.warp_batch.WarpBatchSim; float32, for GPUs)."""
    warp_device: str = ""
    """Warp device for backend "warp" ("cuda:0", "cpu"); "" = warp's default (the GPU if there is one)."""
    seed: int = 0
    """Seed of every random draw."""
    randomization: RandomizationConfig = field(default_factory=RandomizationConfig)
    reward: RewardConfig = field(default_factory=RewardConfig)
    grasp_dir: str | None = None
    """Directory of grasp caches (None = the package data dir)."""
    overlay: str | None = None
    """Path to a mismatch overlay YAML (python -m tactile_iht.mismatch -> overlay.yaml), applied to
    every env's model on top of its randomisation; None = the plain simulator (docs/mismatch.md)."""

    def validate(self) -> None:
        get_object(self.object)
        check_modality(self.modality)
        if not (1 <= self.num_envs <= 100000):
            raise ValueError(f"num_envs must be in [1, 100000], got {self.num_envs}")
        if not (-MAX_TILT_DEG <= self.tilt_deg <= MAX_TILT_DEG):
            raise ValueError(f"tilt_deg must be in [-{MAX_TILT_DEG}, {MAX_TILT_DEG}], got {self.tilt_deg}")
        if not (1 <= self.episode_steps <= 100000):
            raise ValueError(f"episode_steps must be >= 1, got {self.episode_steps}")
        if not (16 <= self.n_points <= 20000):
            raise ValueError(f"n_points must be in [16, 20000], got {self.n_points}")
        lo, hi = self.goal_range
        if not (-0.2 <= lo <= hi <= 0.2):
            raise ValueError(f"goal_range must satisfy -0.2 <= low <= high <= 0.2 m, got {self.goal_range}")
        if not (-0.05 <= self.goal_max_x <= 0.2):
            raise ValueError(f"goal_max_x must be in [-0.05, 0.2] m, got {self.goal_max_x}")
        if self.nthread < 1:
            raise ValueError(f"nthread must be >= 1, got {self.nthread}")
        if self.backend not in BACKENDS:
            raise ValueError(f"backend must be one of {BACKENDS}, got {self.backend!r}")
        r = self.randomization
        if not (0.01 <= r.friction_range[0] <= r.friction_range[1] <= 10):
            raise ValueError(f"randomization.friction_range must be within [0.01, 10], got {r.friction_range}")
        if not (0.005 <= r.mass_range[0] <= r.mass_range[1] <= 5):
            raise ValueError(f"randomization.mass_range must be within [0.005, 5] kg, got {r.mass_range}")
        if self.overlay is not None:
            from ..sim.overlay import load_overlay
            load_overlay(self.overlay)   # ValueError naming the file and the problem

    def to_dict(self) -> dict:
        return asdict(self)


def add_backend_args(ap) -> None:
    """--backend / --warp-device on a training command line (argparse), for EnvConfig."""
    ap.add_argument("--backend", choices=BACKENDS, default="cpu",
                    help="physics: MuJoCo on CPU threads, or MuJoCo Warp (GPU; float32)")
    ap.add_argument("--warp-device", default="", help='warp device for --backend warp ("cuda:0"); default: warp\'s')

