"""``python -m tactile_iht.analysis --manifest runs.yaml --out DIR``: the whole analysis, reproducibly.

Writes to DIR: latent_tsne.{png,csv}, latent_dispersion.{csv,md,png}, latent_correlation.{csv,md},
gait_section_std.{csv,md} (per policy and finger), gait_section_std_groups.{csv,md} (per policy,
object, tilt), gait_section_joints.csv (per rollout and joint), phase_portraits.png,
problems.md (what was skipped and why), report.md (all tables) and summary.json.
Exit status: 0 when at least one analysis produced results, 2 otherwise (bad manifest, or no
recording usable for anything).
"""
from __future__ import annotations

import argparse
import dataclasses
import json
import sys
import time
from pathlib import Path
from typing import Optional, Sequence

from . import figures, gait, latent
from .gait import GaitConfig
from .loader import OutcomeConfig, load_manifest, load_rollout
from .rollout import InputError, Rollout, check_extrinsics
from .tables import write_csv, write_table


@dataclasses.dataclass
class AnalysisConfig:
    """Everything that decides the numbers (stored in summary.json next to them)."""

    seed: int = 0
    """Seed of the bootstrap and of t-SNE."""
    n_boot: int = 1000
    """Bootstrap resamples for the dispersion confidence intervals."""
    ci: float = 0.95
    """Confidence level of the intervals."""
    tsne_max_points: int = 3000
    """z_hat samples fed to t-SNE in all (evenly spaced per rollout)."""
    perplexity: float = 30.0
    """t-SNE perplexity (capped at (N - 1) / 3)."""
    portrait_policies: Optional[tuple] = None
    """Two policy labels for the phase-portrait figure (None: the first two in manifest order)."""
    reference_policy: Optional[str] = None
    """Policy the section spread is compared to, % (None: the first whose label contains
    "proprio", else the first policy)."""
    trim: bool = True
    """Use a recording only while the policy ran (first to last z_hat message)."""
    figures: bool = True
    """Draw the PNGs (and the t-SNE, which exists only for its picture and latent_tsne.csv)."""
    gait: GaitConfig = dataclasses.field(default_factory=GaitConfig)
    outcome: OutcomeConfig = dataclasses.field(default_factory=OutcomeConfig)


def log(msg: str) -> None:
    print(msg, flush=True)


def analyse(rollouts: Sequence[Rollout], out: Path, cfg: AnalysisConfig = AnalysisConfig(),
            problems: Optional[list] = None) -> dict:
    """Run both analyses on arrays (no ROS, no bags) and write every output into ``out``.

    problems: messages gathered while loading (extended here with the analyses' exclusions).
    Returns the summary dict (also written to summary.json).
    """
    out.mkdir(parents=True, exist_ok=True)
    problems = list(problems or [])
    report = ["# Experimental analysis (paper sec. VI-C)\n"]
    summary: dict = {"config": _jsonable(dataclasses.asdict(cfg)), "n_rollouts": len(rollouts), "outputs": []}

    # ---- latent space -------------------------------------------------------------------------
    with_z = []
    for r in rollouts:
        try:
            check_extrinsics(r)
            with_z.append(r)
        except InputError as e:
            problems.append(f"latent space: skipped: {e}")
    log(f"latent space: {len(with_z)} of {len(rollouts)} rollouts have z_hat")
    if with_z:
        rows = latent.dispersion_table(with_z, n_boot=cfg.n_boot, ci=cfg.ci, seed=cfg.seed)
        report.append(write_table(rows, out / "latent_dispersion", "Extrinsics dispersion per group",
                                  f"Mean distance of z_hat to the group centroid (latent units), "
                                  f"{cfg.ci:.0%} bootstrap CI over rollouts ({cfg.n_boot} resamples)."))
        if cfg.figures:
            figures.plot_dispersion(rows, out / "latent_dispersion.png")
            summary["outputs"].append("latent_dispersion.png")
        corr = latent.success_correlation(with_z, rows)
        report.append(write_table(corr, out / "latent_correlation", "Dispersion vs success",
                                  "Negative: dispersed z_hat goes with failure."))
        summary["latent"] = {"groups": rows, "correlation": corr}
        summary["outputs"] += ["latent_dispersion.csv", "latent_correlation.csv"]
        if cfg.figures:
            _tsne(with_z, out, cfg, summary, problems)

    # ---- gait ---------------------------------------------------------------------------------
    sections = []
    for r in rollouts:
        try:
            sections.append((r, gait.rollout_sections(r, cfg.gait)))
        except InputError as e:
            problems.append(f"gait: skipped: {e}")
    log(f"gait: {len(sections)} of {len(rollouts)} rollouts have a Poincaré section")
    if sections:
        secs = [s for _, s in sections]
        policies = list(dict.fromkeys(s.policy for s in secs))
        chosen = list(cfg.portrait_policies) if cfg.portrait_policies else policies[:2]
        for p in chosen:
            if p not in policies:
                problems.append(f"gait: portrait policy {p!r} has no usable rollout (have {policies})")
        chosen = [p for p in chosen if p in policies]
        if len(chosen) < 2:
            problems.append(f"gait: the phase-portrait figure shows {len(chosen)} policy, not two "
                            f"(policies with usable joint states: {policies})")
        # The paper compares tactile policies to Proprio-Only; without a choice, use that one.
        ref = cfg.reference_policy or next((p for p in policies if "proprio" in p.lower()), policies[0])
        if ref not in policies:
            problems.append(f"gait: reference policy {ref!r} has no usable rollout (have {policies}): "
                            "all_vs_ref_pct is n/a")
        note = (f"Standard deviation (ddof={cfg.gait.ddof}) of the joint position at the crossings of "
                f"q_dot = 0 ({cfg.gait.direction}), rad; mean over a finger's joints and the rollouts."
                + (f" all_vs_ref_pct: change of `all` relative to {ref}, %." if ref else ""))
        rows = gait.spread_table(secs, ("policy",), ref)
        report.append(write_table(rows, out / "gait_section_std", "Poincaré section spread per policy and finger", note))
        grows = gait.spread_table(secs, ("policy", "object", "tilt"), ref)
        report.append(write_table(grows, out / "gait_section_std_groups",
                                  "Poincaré section spread per policy, object and tilt", note))
        write_csv(gait.joint_rows(secs), out / "gait_section_joints.csv")
        pairs = [next(pair for pair in sections if pair[1].policy == p) for p in chosen]
        summary["gait"] = {"per_policy": rows, "per_group": grows, "portraits": [r.name for r, _ in pairs]}
        summary["outputs"] += ["gait_section_std.csv", "gait_section_std_groups.csv", "gait_section_joints.csv"]
        if cfg.figures:
            log("gait: drawing the phase portraits ...")
            figures.plot_phase_portraits(pairs, out / "phase_portraits.png", cfg.gait.direction)
            summary["outputs"].append("phase_portraits.png")

    notes = [f"{r.name}: {n}" for r in rollouts for n in r.notes]
    text = "# Problems\n\n" + ("".join(f"- {p}\n" for p in problems) or "none\n")
    if notes:
        text += "\n# Notes\n\n" + "".join(f"- {n}\n" for n in notes)
    (out / "problems.md").write_text(text)
    report.append("\n" + text.replace("# ", "## "))
    (out / "report.md").write_text("\n".join(report).rstrip("\n") + "\n")
    summary["problems"] = problems
    summary["notes"] = notes
    (out / "summary.json").write_text(json.dumps(_jsonable(summary), indent=2))
    return summary


def _tsne(rollouts: Sequence[Rollout], out: Path, cfg: AnalysisConfig, summary: dict, problems: list) -> None:
    """The t-SNE picture and its coordinates (latent_tsne.csv, to restyle the figure elsewhere)."""
    log(f"latent space: t-SNE of up to {cfg.tsne_max_points} samples ...")
    t0 = time.monotonic()
    try:
        y, owner = latent.tsne_embedding(rollouts, cfg.tsne_max_points, cfg.perplexity, cfg.seed)
    except ValueError as e:
        problems.append(f"latent space: no t-SNE: {e}")
        return
    figures.plot_tsne(y, owner, rollouts, out / "latent_tsne.png")
    write_csv([{"rollout": rollouts[i].name, "policy": rollouts[i].policy, "object": rollouts[i].object,
                "tilt": rollouts[i].tilt, "success": rollouts[i].success, "x": float(a), "y": float(b)}
               for i, (a, b) in zip(owner, y)], out / "latent_tsne.csv")
    summary["outputs"] += ["latent_tsne.png", "latent_tsne.csv"]
    log(f"latent space: t-SNE done in {time.monotonic() - t0:.1f} s")


def _jsonable(x):
    if isinstance(x, dict):
        return {str(k): _jsonable(v) for k, v in x.items()}
    if isinstance(x, (list, tuple)):
        return [_jsonable(v) for v in x]
    if isinstance(x, float) and x != x:
        return None  # NaN is not JSON
    if hasattr(x, "item"):
        return _jsonable(x.item())
    return x


def parse_args(argv: Optional[Sequence[str]] = None) -> tuple[Path, Path, AnalysisConfig]:
    d = AnalysisConfig()
    p = argparse.ArgumentParser(prog="python -m tactile_iht.analysis", description=__doc__,
                                formatter_class=argparse.RawDescriptionHelpFormatter)
    p.add_argument("--manifest", required=True, type=Path, help="YAML or CSV: path, policy, object, tilt[, success]")
    p.add_argument("--out", required=True, type=Path, help="output directory (created)")
    p.add_argument("--seed", type=int, default=d.seed, help="seed of the bootstrap and t-SNE")
    p.add_argument("--n-boot", type=int, default=d.n_boot, help="bootstrap resamples for the CIs")
    p.add_argument("--tsne-max-points", type=int, default=d.tsne_max_points,
                   help="z_hat samples in the t-SNE, in all (evenly spaced per rollout)")
    p.add_argument("--perplexity", type=float, default=d.perplexity, help="t-SNE perplexity")
    p.add_argument("--portrait-policies", nargs=2, metavar=("A", "B"), default=None,
                   help="the two policies of the phase-portrait figure (default: first two in the manifest)")
    p.add_argument("--reference-policy", default=None,
                   help="policy the section spread is compared to (default: the one named *proprio*)")
    p.add_argument("--no-figures", action="store_true", help="numbers only: no PNGs, no t-SNE")
    p.add_argument("--no-trim", action="store_true",
                   help="use whole recordings, not only the time the policy ran (first to last z_hat)")
    p.add_argument("--direction", choices=("down", "up"), default=d.gait.direction,
                   help="section crossing direction of q_dot = 0")
    p.add_argument("--velocity", choices=("auto", "recorded", "derivative"), default=d.gait.velocity,
                   help="q_dot from JointState.velocity, from a smoothed dq/dt, or recorded when present")
    p.add_argument("--axis", nargs=3, type=float, default=list(d.outcome.axis),
                   help="translation direction of /object/pose for the outcome (world frame)")
    p.add_argument("--horizon", type=float, default=d.outcome.horizon_s, help="outcome horizon, s")
    p.add_argument("--threshold-mm", type=float, default=1e3 * d.outcome.threshold_m,
                   help="success if the object moved more than this along --axis, mm (paper: 0; raise it "
                        "above the motion-capture noise)")
    a = p.parse_args(argv)
    if a.n_boot < 10:
        p.error(f"--n-boot must be >= 10, got {a.n_boot}")
    cfg = AnalysisConfig(seed=a.seed, n_boot=a.n_boot, tsne_max_points=a.tsne_max_points,
                         perplexity=a.perplexity,
                         portrait_policies=tuple(a.portrait_policies) if a.portrait_policies else None,
                         reference_policy=a.reference_policy, figures=not a.no_figures, trim=not a.no_trim,
                         gait=GaitConfig(direction=a.direction, velocity=a.velocity),
                         outcome=OutcomeConfig(axis=tuple(a.axis), horizon_s=a.horizon,
                                               threshold_m=1e-3 * a.threshold_mm))
    return a.manifest, a.out, cfg


def main(argv: Optional[Sequence[str]] = None) -> int:
    manifest, out, cfg = parse_args(argv)
    try:
        entries = load_manifest(manifest)
    except InputError as e:
        print(f"error: {e}", file=sys.stderr)
        return 2
    rollouts, problems = [], []
    for i, entry in enumerate(entries):
        t0 = time.monotonic()
        try:
            r, probs = load_rollout(entry, cfg.outcome, cfg.trim)
        except InputError as e:
            problems.append(f"load: skipped: {e}")
            log(f"[{i + 1}/{len(entries)}] {entry.path}: SKIPPED: {e}")
            continue
        # Missing arrays are reported by the analysis that skips the rollout for them.
        problems += [f"load: {p}" for p in probs if p not in r.absent.values()]
        rollouts.append(r)
        nq = 0 if r.q is None else len(r.q)
        nz = 0 if r.z_hat is None else len(r.z_hat)
        log(f"[{i + 1}/{len(entries)}] {entry.path}: {r.policy} / {r.object} / {r.tilt:g} deg: "
            f"{nq} joint states, {nz} z_hat, success={r.success} ({time.monotonic() - t0:.1f} s)"
            + "".join(f"\n    problem: {p}" for p in probs))
    summary = analyse(rollouts, out, cfg, problems)
    for p in summary["problems"]:
        print(f"problem: {p}", file=sys.stderr)
    log(f"wrote {len(summary['outputs'])} outputs to {out} (report.md, problems.md, summary.json)")
    return 0 if summary["outputs"] else 2
