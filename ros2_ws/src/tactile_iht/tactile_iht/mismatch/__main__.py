"""python -m tactile_iht.mismatch RECORDING... --held-out REC... --config sim.yaml --out DIR

RECORDING: rosbag2 directories / .mcap files (tactile_iht.io) or .npz array recordings. The
held-out recordings (different commands) gate every accepted effect; without --held-out the last
recording given is held out. --config: YAML of SceneConfig fields (object, tilt_deg, friction,
gains: {kp, kd, tau_max}, ...). --graph-check: every bag replayed through the simulated graph
(sim_graph --replay) without and with the fitted overlay, and without each of its effects in turn
(which ones the graph confirms; overlay_confirmed.yaml), the residuals as the report's last section."""
from __future__ import annotations

import argparse
import sys
from pathlib import Path

import yaml

from ..pd import PDGains
from ..sim.scene import SceneConfig
from .bagio import load_any
from .graph_check import GraphReplayError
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
    ap.add_argument("--replay", default="auto", metavar="auto|whole|SECONDS",
                    help="auto (default): the whole recording unless its replay's measured reproducibility says "
                         "otherwise, then windows of the length it allows; whole; or a window length in seconds "
                         "(windowed replay, each window from the measured state at its start)")
    ap.add_argument("--graph-check", action="store_true",
                    help="replay every bag through the simulated graph without and with overlay.yaml, and without "
                         "each of its effects in turn (which the graph confirms); the report's last section")
    ap.add_argument("--graph-param", action="append", default=[], metavar="NODE.NAME:=VALUE",
                    help="with --graph-check: a sim_graph --param for the replays (e.g. sim_node.mocap_noise:=false)")
    a = ap.parse_args(argv)
    try:
        from .windows import parse_replay
        replay = parse_replay(a.replay)   # a bad value: one line, before anything is loaded or replayed
        recs = [load_any(p) for p in a.recordings]
        held = [load_any(p) for p in a.held_out] if a.held_out else []
        if not held:
            if len(recs) < 2:
                raise RecordingError("need a held-out recording: pass --held-out REC or give >= 2 recordings")
            held = [recs.pop()]
        obj = recs[0].meta.get("object") if recs[0].has_object else "none"
        cfg = scene_config(a.config, obj)
        for r in recs + held:   # a config for another object: one line, before anything is fitted or written
            label = r.meta.get("object")
            if label and str(label) != cfg.object:
                raise RecordingError(f"{r.name}: recorded with object {label!r} (its label), but the config "
                                     f"{a.config or '(default)'} is for object {cfg.object!r}")
        from .analyze import analyze
        from .report import write_report
        only = a.effects.split(",") if a.effects else None
        res = analyze(cfg, recs, held, progress=lambda s: print(s, flush=True), only=only, workers=a.workers,
                      replay=replay)
        js = write_report(res, a.out, cfg.tilt_deg)
        if a.graph_check:
            from . import graph_check
            from .fit import Problem
            from .model import Channel
            from .replay import Replayer
            paths = [("train", p) for p in a.recordings if p not in (a.held_out or [])] + \
                    [("held-out", p) for p in (a.held_out or [a.recordings[-1]])]
            pairs = [(x, r) for x, r in zip(paths, recs + held) if graph_check.is_bag(x[1])]
            if not pairs:
                raise RecordingError("--graph-check needs rosbag2 recordings (the graph replays a bag's commands)")
            sigma = Problem([Channel(Replayer(cfg, r)) for r in recs], []).sigma   # the analysis's noise floors
            import yaml
            fitted = yaml.safe_load((Path(a.out) / "overlay.yaml").read_text())
            alts = {}
            for k, (label, ov) in enumerate(graph_check.alternative_overlays(fitted, js.get("ambiguous") or []).items()):
                alts[label] = Path(a.out) / f"overlay_alternative_{k + 1}.yaml"
                alts[label].write_text(yaml.safe_dump(ov, sort_keys=False))
            say = lambda s: print(s, flush=True)   # noqa: E731
            bags, brecs = [x for x, _ in pairs], [r for _, r in pairs]
            rows = graph_check.check(bags, brecs, sigma, Path(a.out) / "overlay.yaml", Path(a.out) / "graph_replay",
                                     a.graph_param, progress=say, alternatives=alts)
            accepted = [e["effect"] for x in js.get("accepted") or [] for e in x["effects"]]
            conf = graph_check.eliminate(rows, fitted, accepted,
                                         graph_check.graph_runner(bags, brecs, sigma, a.out, a.graph_param, say))
            if conf["overlay"] is not None:
                (Path(a.out) / "overlay_confirmed.yaml").write_text(yaml.safe_dump(conf["overlay"], sort_keys=False))
                conf["overlay"] = str(Path(a.out) / "overlay_confirmed.yaml")
            graph_check.append_to_report(a.out, rows, conf)
            js["graph_confirmation"] = conf
            for r in rows:
                print(f"[mismatch] graph replay {r['recording']} ({r['role']}): before " +
                      ", ".join(f"{g} {v:.2f}x" for g, v in r["before"].items()) + "; after " +
                      ", ".join(f"{g} {v:.2f}x" for g, v in r["after"].items()), flush=True)
                for label, wo_r in r.get("without", {}).items():
                    print(f"[mismatch] graph replay {r['recording']} ({r['role']}) without {label}: " +
                          ", ".join(f"{g} {v:.2f}x" for g, v in wo_r["resid"].items()), flush=True)
                for label, alt in r["alternatives"].items():
                    print(f"[mismatch] graph replay {r['recording']} ({r['role']}) with the ambiguous {label}: " +
                          ", ".join(f"{g} {v:.2f}x" for g, v in alt["resid"].items()), flush=True)
    except (RecordingError, ValueError) as e:
        print(f"mismatch: error: {e}", file=sys.stderr)
        return 2
    except GraphReplayError as e:
        print(f"mismatch: error: {e} (report.md and mismatch.json hold the analysis without the graph check)",
              file=sys.stderr)
        return 1
    if a.graph_check and js.get("graph_confirmation", {}).get("overlay"):
        print(f"[mismatch] not confirmed on the graph: {', '.join(js['graph_confirmation']['dropped'])}; "
              f"use {js['graph_confirmation']['overlay']}", flush=True)
    print(f"[mismatch] verdict: {js['verdict']} ({js['residual_line']}); top-1: {js['top1']}; {res.replay['line']}; "
          f"report: {Path(a.out) / 'report.md'}")
    return 0


if __name__ == "__main__":
    sys.exit(main())
