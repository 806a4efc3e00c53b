"""The checkpoint format: weights plus full provenance (DESIGN.md "Contracts").

A checkpoint is a dict of plain types and tensors, written with ``torch.save`` and read only with
``torch.load(weights_only=True)`` (a checkpoint cannot run code):

    format: "tactile_iht.policy", format_version: 1, kind: "teacher" | "student",
    network: NetworkConfig dict, spec: PolicySpec dict (normalizer statistics included),
    state_dict: the network's tensors, sim: timing dict (dt, substeps, control/PD rates),
    training: the training config dict and progress, provenance: git revision, diff hash, time.
"""
from __future__ import annotations

import hashlib
import os
import subprocess
import time
from dataclasses import dataclass
from pathlib import Path

import torch

from .. import constants as C
from .networks import NetworkConfig, Student, Teacher
from .spec import Normalizer, PolicySpec

FORMAT = "tactile_iht.policy"
FORMAT_VERSION = 1


class CheckpointError(ValueError):
    """A checkpoint is missing, unreadable, or does not fit what the caller expects."""


def sim_timing() -> dict:
    return {"sim_dt": C.SIM_DT, "substeps": C.SUBSTEPS, "control_hz": C.POLICY_HZ, "pd_hz": C.PD_HZ,
            "reskin_hz": C.RESKIN_HZ}


def git_provenance(repo: Path | None = None) -> dict:
    """{'git_rev', 'git_diff_sha256', 'dirty'} of the repository holding this file ('unknown' outside git)."""
    repo = repo or Path(__file__).resolve().parent
    out = {"git_rev": "unknown", "git_diff_sha256": "unknown", "dirty": None}
    try:
        rev = subprocess.run(["git", "rev-parse", "HEAD"], cwd=repo, capture_output=True, text=True, timeout=10)
        if rev.returncode == 0:
            out["git_rev"] = rev.stdout.strip()
            diff = subprocess.run(["git", "diff", "HEAD"], cwd=repo, capture_output=True, timeout=20).stdout
            out["git_diff_sha256"] = hashlib.sha256(diff).hexdigest()
            out["dirty"] = bool(diff)
    except (OSError, subprocess.SubprocessError):
        pass
    return out


def _norm(mod) -> Normalizer:
    return Normalizer(mean=mod.mean.tolist(), var=mod.var.tolist(), clip=mod.clip, eps=mod.eps)


def spec_with_stats(spec: PolicySpec, net: Teacher | Student) -> PolicySpec:
    """A copy of spec whose normalizer fields hold the network's current statistics."""
    d = spec.to_dict()
    d["obs_norm"] = _norm(net.control.obs_norm).__dict__
    if isinstance(net, Student):
        d["proprio_norm"] = _norm(net.encoder.proprio_norm).__dict__
        d["kind"] = "student"
    else:
        d["priv_norm"] = _norm(net.priv_norm).__dict__
        d["priv_dim"] = net.cfg.priv_dim
        d["kind"] = "teacher"
    return PolicySpec.from_dict(d)


def save_checkpoint(path: str | os.PathLike, net: Teacher | Student, spec: PolicySpec,
                    training: dict | None = None, extra: dict | None = None) -> Path:
    """Write net + provenance atomically (tmp file, then rename). Returns the path."""
    path = Path(path)
    path.parent.mkdir(parents=True, exist_ok=True)
    spec = spec_with_stats(spec, net)
    ckpt = {
        "format": FORMAT, "format_version": FORMAT_VERSION, "kind": spec.kind,
        "network": net.cfg.to_dict(), "spec": spec.to_dict(),
        "state_dict": {k: v.detach().cpu().clone() for k, v in net.state_dict().items()},
        "sim": sim_timing(), "training": dict(training or {}),
        "provenance": {**git_provenance(), "created_unix": time.time(), "torch": str(torch.__version__)},
        "extra": dict(extra or {}),
    }
    tmp = path.with_suffix(path.suffix + ".tmp")
    torch.save(ckpt, tmp)
    os.replace(tmp, path)
    return path


@dataclass
class Checkpoint:
    kind: str
    network: NetworkConfig
    spec: PolicySpec
    state_dict: dict
    sim: dict
    training: dict
    provenance: dict
    extra: dict
    path: Path

    def build(self) -> Teacher | Student:
        """The network with weights loaded, in eval mode."""
        net = Teacher(self.network) if self.kind == "teacher" else Student(self.network)
        try:
            net.load_state_dict(self.state_dict, strict=True)
        except RuntimeError as e:
            raise CheckpointError(f"checkpoint {self.path}: weights do not fit its network config: {e}") from None
        return net.eval()


def load_checkpoint(path: str | os.PathLike, expect_kind: str | None = None) -> Checkpoint:
    """Read and validate a checkpoint (weights_only=True). Raises CheckpointError with the reason."""
    path = Path(path)
    if not path.is_file():
        raise CheckpointError(f"policy checkpoint not found: {path}")
    try:
        raw = torch.load(path, map_location="cpu", weights_only=True)
    except Exception as e:  # noqa: BLE001 (pickle/zip errors have many types)
        raise CheckpointError(f"cannot read policy checkpoint {path} (corrupt, or not a weights-only "
                              f"torch checkpoint): {type(e).__name__}: {e}") from None
    if not isinstance(raw, dict) or raw.get("format") != FORMAT:
        raise CheckpointError(f"{path} is not a {FORMAT} checkpoint (format={raw.get('format') if isinstance(raw, dict) else type(raw).__name__!r})")
    if raw.get("format_version") != FORMAT_VERSION:
        raise CheckpointError(f"{path}: checkpoint format version {raw.get('format_version')} is not supported "
                              f"(this code reads {FORMAT_VERSION})")
    missing = [k for k in ("kind", "network", "spec", "state_dict", "sim") if k not in raw]
    if missing:
        raise CheckpointError(f"{path}: checkpoint lacks {missing}")
    kind = raw["kind"]
    if kind not in ("teacher", "student"):
        raise CheckpointError(f"{path}: unknown checkpoint kind {kind!r}")
    if expect_kind is not None and kind != expect_kind:
        raise CheckpointError(f"{path} holds a {kind} policy, expected a {expect_kind}")
    try:
        spec = PolicySpec.from_dict(raw["spec"])
        net = NetworkConfig.from_dict(raw["network"])
    except (TypeError, ValueError) as e:
        raise CheckpointError(f"{path}: invalid policy spec or network config: {e}") from None
    n_ctx, s_ctx = (net.history, net.long_history, net.long_stride), (spec.history, spec.long_history, spec.long_stride)
    if net.obs_dim != spec.obs_dim or net.z_dim != spec.extrinsics_dim or (kind == "student" and n_ctx != s_ctx):
        raise CheckpointError(f"{path}: network config (obs {net.obs_dim}, z {net.z_dim}, history/long/stride {n_ctx}) "
                              f"does not match its spec (obs {spec.obs_dim}, z {spec.extrinsics_dim}, {s_ctx})")
    sim = raw["sim"]
    if abs(float(sim.get("control_hz", -1)) - spec.control_hz) > 1e-9:
        raise CheckpointError(f"{path}: sim control rate {sim.get('control_hz')} Hz differs from the spec's {spec.control_hz} Hz")
    return Checkpoint(kind=kind, network=net, spec=spec, state_dict=raw["state_dict"], sim=sim,
                      training=raw.get("training", {}), provenance=raw.get("provenance", {}),
                      extra=raw.get("extra", {}), path=path)


def make_test_checkpoint(path: str | os.PathLike, modality: str = "s3_axis", kind: str = "student",
                         seed: int = 0) -> Path:
    """A randomly initialized checkpoint in the real format (for other engineers' tests)."""
    torch.manual_seed(seed)
    cfg = NetworkConfig()
    net = Student(cfg) if kind == "student" else Teacher(cfg)
    spec = PolicySpec(modality=modality, kind=kind, priv_dim=cfg.priv_dim)
    return save_checkpoint(path, net, spec, training={"note": "random weights (make_test_checkpoint)"})
