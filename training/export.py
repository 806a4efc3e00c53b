"""Copy trained checkpoints into the core package's data dir (what the demo and policy_node load).

    python -m training.export --runs training/runs
"""
from __future__ import annotations

import argparse
import shutil
from pathlib import Path

from tactile_iht.policy.checkpoint import load_checkpoint
from tactile_iht.tactile.skin import MODALITIES

DEST = Path(__file__).resolve().parent.parent / "ros2_ws/src/tactile_iht/tactile_iht/data/policies"


def main(argv=None) -> None:
    ap = argparse.ArgumentParser()
    ap.add_argument("--runs", type=Path, default=Path("training/runs"))
    ap.add_argument("--dest", type=Path, default=DEST)
    a = ap.parse_args(argv)
    a.dest.mkdir(parents=True, exist_ok=True)
    pairs = [(a.runs / "teacher" / "teacher.pt", "teacher.pt")] + [(a.runs / m / "student.pt", f"{m}.pt") for m in MODALITIES]
    for src, name in pairs:
        if not src.exists():
            print(f"skip {name}: {src} missing")
            continue
        ck = load_checkpoint(src)   # validates before shipping
        shutil.copy(src, a.dest / name)
        print(f"{name}: {ck.kind} {ck.spec.modality} {src.stat().st_size / 1e6:.2f} MB, "
              f"{ck.training.get('env_steps')} steps")


if __name__ == "__main__":
    main()
