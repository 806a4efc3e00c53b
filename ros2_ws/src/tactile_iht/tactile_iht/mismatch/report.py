"""Report: JSON (effects, parameters, intervals, held-out residual before/after, unexplained),
Markdown with PNG plots, and the overlay YAML."""
from __future__ import annotations

import json
from pathlib import Path

import numpy as np

from .analyze import Analysis, residual_line
from ..sim.overlay import save_overlay
from .overlay import overlay_from_state


def to_json(a: Analysis) -> dict:
    acc = [e["effect"] for x in a.accepted for e in x["effects"]]
    return {"verdict": a.verdict, "residual_line": residual_line(a), "above_threshold": a.above_threshold,
            "top1": acc[0] if acc else None, "accepted": a.accepted,
            "candidates": a.candidates, "residual_norm_rms": a.residual, "unexplained": a.unexplained,
            "ambiguous": [{k: x.get(k) for k in ("alternatives", "estimates", "reason", "fix", "delay_evidence", "dbic", "held_gain")}
                          for x in a.ambiguous],
            "unchecked": a.unchecked, "unidentifiable": a.unidentifiable, "locate": a.locate, "warnings": a.warnings,
            "runtime_s": a.runtime_s, "replay": a.replay,
            "note": "residuals are normalised by the per-channel noise floor estimated from the data (1 = noise)"}


def _plots(a: Analysis, out: Path) -> list[str]:
    import matplotlib
    matplotlib.use("Agg")
    import matplotlib.pyplot as plt
    files = []
    b = {c["channel"]: c["rms"] for c in a.locate["before"]["channels"]}
    f = {c["channel"]: c["rms"] for c in a.locate["after"]["channels"]}
    names = [c["channel"] for c in a.locate["before"]["channels"]][:40]
    fig, ax = plt.subplots(figsize=(12, 4))
    x = np.arange(len(names))
    ax.bar(x - 0.2, [b[n] for n in names], 0.4, label="before")
    ax.bar(x + 0.2, [f.get(n, np.nan) for n in names], 0.4, label="after")
    ax.axhline(1.0, color="k", lw=0.8, ls="--", label="noise floor")
    ax.set_xticks(x, names, rotation=90, fontsize=7)
    ax.set_yscale("log"); ax.set_ylabel("residual RMS / noise"); ax.legend(); ax.set_title("residual per channel (ranked)")
    fig.tight_layout(); fig.savefig(out / "residual_channels.png", dpi=90); plt.close(fig)
    files.append("residual_channels.png")
    prob = a.problem
    if prob is not None:
        from .model import State
        c = prob.held[0] if prob.held else prob.train[0]
        s0, s1 = prob.simulate([c], [State(), a.state])[0]
        r0 = prob.blocks(c, s0, State())["q"]
        r1 = prob.blocks(c, s1, a.state)["q"]
        j = int(np.argmax(np.mean(r0 ** 2, 0)))
        t = c.rec.t_js - c.rec.t_js[0]
        fig, ax = plt.subplots(figsize=(12, 3.5))
        ax.plot(t, r0[:, j], lw=0.6, label="before"); ax.plot(t, r1[:, j], lw=0.6, label="after")
        for w in a.locate["before"]["windows"][:5]:
            if w["recording"] == c.rec.name:
                ax.axvspan(w["t0"], w["t1"], color="r", alpha=0.1)
        ax.set_xlabel("s"); ax.set_ylabel("residual / noise"); ax.legend()
        ax.set_title(f"{c.rec.name}: joint {j} (held-out if given), worst windows shaded")
        fig.tight_layout(); fig.savefig(out / "residual_time.png", dpi=90); plt.close(fig)
        files.append("residual_time.png")
    rows = [(e["effect"], p, v["value"], v["ci95"]) for x in a.accepted + a.candidates for e in x["effects"]
            for p, v in e["params"].items() if v["ci95"]]
    seen, uniq = set(), []
    for r in rows:
        if (r[0], r[1]) not in seen:
            seen.add((r[0], r[1])); uniq.append(r)
    if uniq:
        uniq = uniq[:30]
        fig, ax = plt.subplots(figsize=(8, 0.3 * len(uniq) + 1))
        for i, (e, p, v, ci) in enumerate(uniq):
            scale = max(abs(v), abs(ci[0]), abs(ci[1]), 1e-12)
            ax.errorbar(v / scale, i, xerr=[[(v - ci[0]) / scale], [(ci[1] - v) / scale]], fmt="o")
        ax.axvline(0, color="k", lw=0.5)
        ax.set_yticks(range(len(uniq)), [f"{e}.{p} = {v:.4g}" for e, p, v, _ in uniq], fontsize=7)
        ax.set_xlabel("estimate with 95 % interval (scaled per row)")
        fig.tight_layout(); fig.savefig(out / "estimates.png", dpi=90); plt.close(fig)
        files.append("estimates.png")
    return files


def write_report(a: Analysis, out: str | Path, tilt_deg: float = 0.0) -> dict:
    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    js = to_json(a)
    acc = [e["effect"] for x in a.accepted for e in x["effects"]]
    ov = overlay_from_state(a.state, acc, tilt_deg)
    save_overlay(ov, out / "overlay.yaml")
    (out / "mismatch.json").write_text(json.dumps(js, indent=1, default=float))
    files = _plots(a, out)
    L = [f"# Sim-vs-real mismatch report", "", f"**Verdict: {a.verdict}** ({residual_line(a)})", ""]
    if a.replay:
        L += [f"Replay: {a.replay['line'][len('replay: '):]}", ""]
    if acc:
        L += ["## Named effects (accepted)", "", "| effect | parameter | value | 95 % CI | dBIC | held-out gain |", "|---|---|---|---|---|---|"]
        for x in a.accepted:
            for e in x["effects"]:
                for p, v in e["params"].items():
                    ci = "n/a" if v["ci95"] is None else f"[{v['ci95'][0]:.4g}, {v['ci95'][1]:.4g}]"
                    L.append(f"| {e['effect']} | {p} | {v['value']:.4g} {v.get('unit', e['unit'])} | {ci} | {x['dbic']:.0f} | {100 * x['held_gain']:.0f} % |")
        for x in a.accepted:
            for e in x["effects"]:
                if e.get("weakly_excited_but_named"):
                    L += ["", f"- **{e['effect']}: named although weakly excited:** {e['weakly_excited_but_named']}"]
                if e.get("not_identified"):
                    L += ["", f"- **{e['effect']}: not identified:** {e['not_identified']['reason']}. Fix: {e['not_identified']['fix']}"]
        L += ["", "Overlay for the simulator: `overlay.yaml` (see docs/mismatch.md for where sim_node/training apply it).", ""]
        if "encoder_offset" in acc:
            L += ["encoder_offset is not in the overlay: it is the robot's calibration error; correct the hand's joint "
                  "zero by the offsets above (the reading minus o is the link angle).", ""]
    if a.ambiguous:
        L += ["## Found but not nameable from this data (not in the overlay)", ""]
        for x in a.ambiguous:
            est = "; ".join(f"{n}: " + ", ".join(f"{p} = {v:.4g}" for p, v in ps.items()) for n, ps in x.get("estimates", {}).items())
            L.append(f"- **ambiguous: {' or '.join(x['alternatives'])}** ({est}). {x['reason']}. Fix: {x['fix']}")
        L += ["", "The 'after' residuals below include these fitted values.", ""]
    if a.unchecked:
        L += [f"Not checked (the object barely moves): {', '.join(a.unchecked)}; see 'Not identifiable' below.", ""]
    L += ["## Residual (normalised: 1 = noise floor)", "", "| group | train before | train after | held-out before | held-out after |", "|---|---|---|---|---|"]
    for g in a.residual["before"]["train"]:
        L.append(f"| {g} | {a.residual['before']['train'][g]:.2f} | {a.residual['after']['train'][g]:.2f} | "
                 f"{a.residual['before']['held'].get(g, float('nan')):.2f} | {a.residual['after']['held'].get(g, float('nan')):.2f} |")
    L += ["", "## Where (before)", "", "Top channels: " + ", ".join(f"{c['channel']} ({c['rms']:.1f})" for c in a.locate["before"]["channels"][:6]),
          "", "Worst windows: " + ", ".join(f"{w['recording']} {w['t0']:.0f}-{w['t1']:.0f} s ({w['worst_joint']}, {w['rms']:.1f})" for w in a.locate["before"]["windows"][:5]),
          "", "Regimes: " + ", ".join(f"{k} {v:.2f}" for k, v in a.locate["before"]["regimes"].items()), ""]
    if a.above_threshold and not a.unexplained:
        L += ["## Residual left above noise", ""] + [
            f"- {x['group']}: held-out residual {x['held_rms_norm']:.1f} x noise, above the noise-and-reproducibility "
            f"threshold {x['threshold']:.1f} x (most of the excess is explained, not all of it)" for x in a.above_threshold] + [""]
    if a.unexplained:
        L += ["## Unexplained", ""]
        for u in a.unexplained:
            L.append(f"- {u['group']}: held-out residual {u['held_rms_norm']:.1f} x noise ({100 * u['excess_left']:.0f} % of the "
                     f"excess left); channels " + ", ".join(c["channel"] for c in u["top_channels"]) +
                     "; windows " + ", ".join(f"{w['recording']} {w['t0']:.0f}-{w['t1']:.0f} s" for w in u["windows"]))
            if u.get("structure"):
                L.append(f"  - {100 * u['line_in_q_share']:.0f} % of it is {u.get('outside_library') or u['structure']}")
        L.append("")
    L += ["## All candidates (round 1)", "", "| effect | dBIC | held-out gain | CI excludes null |", "|---|---|---|---|"]
    for x in sorted(a.candidates, key=lambda x: x["dbic"]):
        L.append(f"| {x['effects'][0]['effect']} | {x['dbic']:.1f} | {100 * x['held_gain']:.1f} % | {x['effects'][0]['ci_excludes_null']} |")
    if a.unidentifiable:
        named = {e["effect"] for x in a.accepted for e in x["effects"]}
        L += ["", "## Not identifiable from these recordings", ""] + [
            f"- {k}: {v}" + (" (named nevertheless: see 'Named effects' for why both hold)" if k in named else "")
            for k, v in a.unidentifiable.items()]
    if a.warnings:
        L += ["", "## Warnings", ""] + [f"- {w}" for w in a.warnings]
    L += [""] + [f"![{f}]({f})" for f in files]
    (out / "report.md").write_text("\n".join(L) + "\n")
    return js
