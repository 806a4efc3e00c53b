"""The paper's two networks (facts 2.1, 2.2), in torch.

- :class:`ControlPolicy`: actor MLP [512, 256, 128] (ELU after every layer) on
  normalized actor obs (99) + z (8) -> action mean (16, policy order), a shared value head and a
  state-independent log-std. Trained in stage 1, frozen in stage 2.
- :class:`Teacher`: privileged encoder MLP priv -> 256 -> 128 -> 8 + tanh gives z; + ControlPolicy.
- :class:`StudentEncoder`: per-step token = normalized proprio (32) + tactile (48) -> Linear(80, 32)
  + ReLU, a learnable CLS token, sinusoidal positions of each token's age in control steps plus a
  learned segment embedding (long context / recent), a 2-layer 2-head width-32 transformer
  encoder, CLS output -> Linear(32, 8) + tanh = z_hat. :class:`Student` = encoder + frozen control.
  The long context (``long_history`` rows every ``long_stride`` steps before the recent
  ``history``) is ours: the release's 1.5 s window cannot tell how far the object has gone.

Normalizers are modules (:class:`RunningNorm`) so the network takes raw observations; their
statistics are also copied into the checkpoint's PolicySpec for the record. Where this differs from
the release: the transformer's feed-forward width is a config value (default 256 instead of
PyTorch's 2048, for CPU speed) and dropout is 0 (the release kept the model in eval mode anyway).
"""
from __future__ import annotations

import math
from dataclasses import asdict, dataclass, field

import torch
from torch import nn

from .. import constants as C


class RunningNorm(nn.Module):
    """Per-element running mean/var (float64 buffers, count starts at 1e-4 with mean 0, var 1).
    forward: clip((x - mean) / sqrt(var + eps), -clip, clip) as float32. Shape (..., *shape)."""

    def __init__(self, size: int, clip: float = 5.0, eps: float = 1e-5):
        super().__init__()
        self.clip, self.eps = float(clip), float(eps)
        self.register_buffer("mean", torch.zeros(size, dtype=torch.float64))
        self.register_buffer("var", torch.ones(size, dtype=torch.float64))
        self.register_buffer("count", torch.tensor(1e-4, dtype=torch.float64))

    @torch.no_grad()
    def update(self, x: torch.Tensor) -> None:
        x = x.reshape(-1, self.mean.shape[0]).to(torch.float64)
        n = x.shape[0]
        if n == 0:
            return
        bm, bv = x.mean(0), x.var(0, unbiased=False)
        tot = self.count + n
        delta = bm - self.mean
        self.mean += delta * n / tot
        self.var.copy_((self.var * self.count + bv * n + delta ** 2 * self.count * n / tot) / tot)
        self.count.copy_(tot)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        m, v = self.mean.to(x.dtype), self.var.to(x.dtype)
        return ((x - m) / torch.sqrt(v + self.eps)).clamp(-self.clip, self.clip)

    def denormalize(self, y: torch.Tensor) -> torch.Tensor:
        return y * torch.sqrt(self.var.to(y.dtype) + self.eps) + self.mean.to(y.dtype)


def mlp(sizes: list[int], act_last: bool) -> nn.Sequential:
    layers: list[nn.Module] = []
    for i in range(len(sizes) - 1):
        lin = nn.Linear(sizes[i], sizes[i + 1])
        nn.init.zeros_(lin.bias)
        layers.append(lin)
        if act_last or i < len(sizes) - 2:
            layers.append(nn.ELU())
    return nn.Sequential(*layers)


@dataclass
class NetworkConfig:
    """Sizes of both networks (defaults: the paper's)."""

    obs_dim: int = 99
    """Actor observation size."""
    priv_dim: int = 42
    """Privileged vector size (tactile_iht.envs.iht_env.PRIV_LAYOUT)."""
    z_dim: int = C.EXTRINSICS_DIM
    """Extrinsics size."""
    action_dim: int = C.NUM_JOINTS
    """Action size."""
    priv_hidden: list[int] = field(default_factory=lambda: [256, 128])
    """Privileged encoder hidden sizes."""
    actor_hidden: list[int] = field(default_factory=lambda: [512, 256, 128])
    """Actor MLP sizes."""
    init_log_std: float = -0.7
    """Initial log-std of the Gaussian policy (rl_feasibility used -0.7; the release 0)."""
    proprio_dim: int = 32
    """Per-step proprio token part."""
    tactile_dim: int = 48
    """Per-step tactile token part (kept for every modality; masked channels are zero)."""
    history: int = 30
    """Student recent-history length (steps)."""
    long_history: int = 0
    """Student long-context rows before the recent ones (0 = none)."""
    long_stride: int = 1
    """Control steps between long-context rows."""
    width: int = 32
    """Transformer width."""
    layers: int = 2
    """Transformer layers."""
    heads: int = 2
    """Attention heads."""
    ff_dim: int = 256
    """Transformer feed-forward width."""

    def to_dict(self) -> dict:
        return asdict(self)

    @staticmethod
    def from_dict(d: dict) -> "NetworkConfig":
        known = set(NetworkConfig.__dataclass_fields__)
        bad = sorted(set(d) - known)
        if bad:
            raise ValueError(f"unknown network config fields {bad}")
        return NetworkConfig(**d)


class ControlPolicy(nn.Module):
    """obs (B, obs_dim) raw, z (B, z_dim) -> mu (B, 16) policy order, value (B,) denormalized."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.obs_norm = RunningNorm(cfg.obs_dim)
        self.value_norm = RunningNorm(1)
        self.trunk = mlp([cfg.obs_dim + cfg.z_dim] + list(cfg.actor_hidden), act_last=True)
        self.mu = nn.Linear(cfg.actor_hidden[-1], cfg.action_dim)
        self.value = nn.Linear(cfg.actor_hidden[-1], 1)
        nn.init.zeros_(self.mu.bias)
        nn.init.zeros_(self.value.bias)
        with torch.no_grad():   # small initial actions: the hand starts from a held grasp
            self.mu.weight.mul_(0.01)
        self.log_std = nn.Parameter(torch.full((cfg.action_dim,), float(cfg.init_log_std)))

    def forward(self, obs: torch.Tensor, z: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        h = self.trunk(torch.cat([self.obs_norm(obs), z], dim=-1))
        return self.mu(h), self.value(h).squeeze(-1)


class Teacher(nn.Module):
    """Stage 1: priv (B, priv_dim) raw -> z = tanh(MLP) (B, 8); + ControlPolicy."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.cfg = cfg
        self.priv_norm = RunningNorm(cfg.priv_dim)
        self.priv_enc = mlp([cfg.priv_dim] + list(cfg.priv_hidden) + [cfg.z_dim], act_last=False)
        self.control = ControlPolicy(cfg)

    def encode(self, priv: torch.Tensor) -> torch.Tensor:
        return torch.tanh(self.priv_enc(self.priv_norm(priv)))

    def forward(self, obs: torch.Tensor, priv: torch.Tensor):
        """-> mu (B, 16), normalized value (B,), z (B, 8)."""
        z = self.encode(priv)
        mu, v = self.control(obs, z)
        return mu, v, z


def sinusoidal_positions(n: int, d: int) -> torch.Tensor:
    """(n, d) standard sine/cosine position table."""
    pos = torch.arange(n, dtype=torch.float32)[:, None]
    div = torch.exp(torch.arange(0, d, 2, dtype=torch.float32) * (-math.log(10000.0) / d))
    pe = torch.zeros(n, d)
    pe[:, 0::2] = torch.sin(pos * div)
    pe[:, 1::2] = torch.cos(pos * div[: d // 2])
    return pe


class StudentEncoder(nn.Module):
    """proprio (B, T, 32) raw, tactile (B, T, 48) -> z_hat (B, 8) in (-1, 1)."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.cfg = cfg
        self.proprio_norm = RunningNorm(cfg.proprio_dim)
        self.pre = nn.Sequential(nn.Linear(cfg.proprio_dim + cfg.tactile_dim, cfg.width), nn.ReLU())
        self.cls = nn.Parameter(torch.randn(1, 1, cfg.width) * 0.02)
        L, H, S = cfg.long_history, cfg.history, cfg.long_stride
        self.seq_len = L + H
        age = torch.cat([S * torch.arange(L - 1, -1, -1), torch.arange(H - 1, -1, -1)]).long()   # steps old
        table = sinusoidal_positions(int(age.max()) + 2, cfg.width)
        self.register_buffer("pos", torch.cat([table[:1], table[age + 1]])[None], persistent=False)   # CLS first
        self.segment = nn.Parameter(torch.zeros(2, cfg.width)) if L > 0 else None
        self.register_buffer("seg_id", torch.cat([torch.zeros(L), torch.ones(H)]).long(), persistent=False)
        layer = nn.TransformerEncoderLayer(cfg.width, cfg.heads, dim_feedforward=cfg.ff_dim, dropout=0.0,
                                           batch_first=True)
        self.encoder = nn.TransformerEncoder(layer, cfg.layers, enable_nested_tensor=False)
        self.head = nn.Linear(cfg.width, cfg.z_dim)

    def forward(self, proprio: torch.Tensor, tactile: torch.Tensor) -> torch.Tensor:
        if proprio.shape[1] != self.seq_len or tactile.shape[1] != self.seq_len:
            raise ValueError(f"student history must be {self.seq_len} rows ({self.cfg.long_history} long-context + "
                             f"{self.cfg.history} recent), got {proprio.shape[1]} and {tactile.shape[1]}")
        tok = self.pre(torch.cat([self.proprio_norm(proprio), tactile], dim=-1))
        if self.segment is not None:
            tok = tok + self.segment[self.seg_id]
        tok = torch.cat([self.cls.expand(tok.shape[0], -1, -1), tok], dim=1) + self.pos
        return torch.tanh(self.head(self.encoder(tok)[:, 0]))


class Student(nn.Module):
    """Stage 2: StudentEncoder + the teacher's ControlPolicy (frozen by the trainer)."""

    def __init__(self, cfg: NetworkConfig):
        super().__init__()
        self.cfg = cfg
        self.encoder = StudentEncoder(cfg)
        self.control = ControlPolicy(cfg)

    def forward(self, obs: torch.Tensor, proprio: torch.Tensor, tactile: torch.Tensor):
        """-> mu (B, 16), normalized value (B,), z_hat (B, 8)."""
        z = self.encoder(proprio, tactile)
        mu, v = self.control(obs, z)
        return mu, v, z
