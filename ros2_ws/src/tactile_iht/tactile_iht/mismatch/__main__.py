"""python -m tactile_iht.mismatch RECORDING... --held-out REC... --config sim.yaml --out DIR

RECORDING: rosbag2 directories / .mcap files (tactile_iht.io) or .npz array recordings. The
held-out recordings (different commands) gate every accepted effect; without --held-out the last
recording given is held out. --config: YAML of SceneConfig fields (object, tilt_deg, friction,
gains: {kp, kd, tau_max}, ...)."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ..pd import PDGains
from ..sim.scene import SceneConfig
from .bagio import load_any
from .recording import RecordingError


def scene_config(path: str | None, default_object: str | None) -> SceneConfig:
    d = {}
    if path:
        d = yaml.safe_load(Path(path).read_text()) or {}
        if not isinstance(d, dict):
            raise ValueError(f"{path}: expected a mapping of SceneConfig fields")
    fields = set(SceneConfig.__dataclass_fields__)
    bad = set(d) - fields
    if bad:
        raise ValueError(f"{path}: unknown SceneConfig fields {sorted(bad)}; known: {sorted(fields)}")
    if "gains" in d:
        d["gains"] = PDGains(**d["gains"])
    if "com_offset" in d:
        d["com_offset"] = tuple(d["com_offset"])
    if "object" not in d and default_object:
        d["object"] = default_object
    cfg = SceneConfig(**d)
    cfg.validate()
    return cfg


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tactile_iht.mismatch", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("recordings", nargs="+")
    ap.add_argument("--held-out", nargs="*", default=None)
    ap.add_argument("--config", default=None)
    ap.add_argument("--out", required=True)
    ap.add_argument("--effects", default=None, help="comma-separated subset of the library (default: all)")
    ap.add_argument("--workers", type=int, default=None,
                    help="candidate fits run at once (default: one per two cores, at least 2)")
    a = ap.parse_args(argv)
    try:
        recs = [load_any(p) for p in a.recordings]
        held = [load_any(p) for p in a.held_out] if a.held_out else []
        if not held:
            if len(recs) < 2:
                raise RecordingError("need a held-out recording: pass --held-out REC or give >= 2 recordings")
            held = [recs.pop()]
        obj = recs[0].meta.get("object") if recs[0].has_object else "none"
        cfg = scene_config(a.config, obj)
        from .analyze import analyze
        from .report import write_report
        only = a.effects.split(",") if a.effects else None
        res = analyze(cfg, recs, held, progress=lambda s: print(s, flush=True), only=only, workers=a.workers)
        js = write_report(res, a.out, cfg.tilt_deg)
    except (RecordingError, ValueError) as e:
        print(f"mismatch: error: {e}", file=sys.stderr)
        return 2
    print(f"[mismatch] verdict: {js['verdict']}; top-1: {js['top1']}; report: {Path(a.out) / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
