"""python -m tactile_iht.eval BAG... --out DIR

Evaluates each bag (one rollout each), writes per-bag plots (DIR/<bag>/displacement.png,
tactile_raster.png, joints.png), DIR/rollouts.csv, DIR/table.md and DIR/table.csv (Table-I
style), DIR/summary.json and DIR/displacement_all.png. Exit status 0 when every bag was
evaluated, 1 when some failed (each named on stderr), 2 when none could be.
"""
from __future__ import annotations

import argparse
import json
import math
import sys
from dataclasses import asdict
from pathlib import Path

from tqdm import tqdm

from ..io import BagError
from . import plots
from .bags import evaluate_bag
from .metrics import TIME_LIMIT_S
from .table import aggregate, markdown_table, write_rollouts_csv, write_rows_csv


def _json_safe(x):
    if isinstance(x, float) and math.isnan(x):
        return None
    if isinstance(x, dict):
        return {k: _json_safe(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_json_safe(v) for v in x]
    return x


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(prog="python -m tactile_iht.eval", description=__doc__,
                                 formatter_class=argparse.RawDescriptionHelpFormatter)
    ap.add_argument("bags", nargs="+", help="rosbag2 directories (or .mcap files), one rollout each")
    ap.add_argument("--out", required=True, help="output directory")
    ap.add_argument("--policy", help="policy label for every bag (default: the bag's custom_data 'policy')")
    ap.add_argument("--object", dest="object_name", help="object label (default: custom_data 'object')")
    ap.add_argument("--tilt", type=float, help="hand tilt, degrees (default: custom_data 'tilt_deg')")
    ap.add_argument("--goal", help="goal position 'x y z' in world, m (default: custom_data 'goal')")
    ap.add_argument("--time-limit", type=float, default=TIME_LIMIT_S, help="s (paper: 120)")
    ap.add_argument("--threshold", type=float, default=0.0, help="success distance threshold, m (paper: 0)")
    ap.add_argument("--no-plots", action="store_true", help="skip the per-bag plots")
    args = ap.parse_args(argv)
    out = Path(args.out)
    out.mkdir(parents=True, exist_ok=True)
    evals, failed = [], []
    for path in tqdm(args.bags, desc="bags", unit="bag", disable=len(args.bags) < 2):
        try:
            ev = evaluate_bag(path, policy=args.policy, object_name=args.object_name, tilt_deg=args.tilt,
                              goal=args.goal, time_limit_s=args.time_limit, success_threshold_m=args.threshold,
                              plots_dir=None if args.no_plots else out / Path(path).name, progress=True)
        except (BagError, ValueError, OSError) as e:
            print(f"[eval] {path}: {e}", file=sys.stderr)
            failed.append(str(path))
            continue
        for p in ev.problems:
            print(f"[eval] {path}: note: {p}", file=sys.stderr)
        evals.append(ev)
    if not evals:
        print("[eval] no bag could be evaluated", file=sys.stderr)
        return 2
    rollouts = [e.rollout for e in evals]
    rows = aggregate(rollouts)
    write_rollouts_csv(rollouts, out / "rollouts.csv")
    write_rows_csv(rows, out / "table.csv")
    table = markdown_table(rows)
    (out / "table.md").write_text(table)
    plots.plot_displacement(out / "displacement_all.png",
                            [(f"{e.rollout.policy} {Path(e.rollout.source).name}", e.t, e.displacement_m) for e in evals])
    summary = {"rollouts": [dict(source=r.source, policy=r.policy, object=r.object, tilt_deg=r.tilt_deg,
                                 **r.metrics.as_dict()) for r in rollouts],
               "table": [asdict(r) for r in rows], "failed": failed,
               "settings": {"time_limit_s": args.time_limit, "success_threshold_m": args.threshold}}
    (out / "summary.json").write_text(json.dumps(_json_safe(summary), indent=2))
    print(table)
    return 1 if failed else 0


if __name__ == "__main__":
    sys.exit(main())
