"""Rows of named values -> CSV and Markdown tables (the same rows, so the two never disagree)."""
from __future__ import annotations

import csv
import math
from pathlib import Path
from typing import Sequence


def _fmt(v, digits: int) -> str:
    if isinstance(v, float):
        if math.isnan(v):
            return "n/a"
        return f"{v:.{digits}g}"
    return str(v)


def write_csv(rows: Sequence[dict], path: Path) -> None:
    """Full-precision CSV; the header is the union of the rows' keys in first-appearance order."""
    keys = list(dict.fromkeys(k for r in rows for k in r))
    with open(path, "w", newline="") as f:
        w = csv.DictWriter(f, fieldnames=keys)
        w.writeheader()
        for r in rows:
            w.writerow({k: (repr(v) if isinstance(v, float) else v) for k, v in r.items()})


def markdown(rows: Sequence[dict], digits: int = 4, headers: dict | None = None) -> str:
    """A GitHub-flavoured Markdown table, floats to ``digits`` significant digits (the CSV keeps
    them all); ``headers`` renames columns (e.g. to add units)."""
    if not rows:
        return "(no rows)\n"
    keys = list(dict.fromkeys(k for r in rows for k in r))
    names = [(headers or {}).get(k, k) for k in keys]
    lines = ["| " + " | ".join(names) + " |", "|" + "|".join("---" for _ in keys) + "|"]
    for r in rows:
        lines.append("| " + " | ".join(_fmt(r.get(k, ""), digits) for k in keys) + " |")
    return "\n".join(lines) + "\n"


def write_table(rows: Sequence[dict], stem: Path, title: str, note: str = "", digits: int = 4,
                headers: dict | None = None) -> str:
    """Write ``stem``.csv and ``stem``.md; returns the Markdown section (title, note, table)."""
    write_csv(rows, stem.with_suffix(".csv"))
    text = f"## {title}\n\n" + (f"{note}\n\n" if note else "") + markdown(rows, digits, headers)
    stem.with_suffix(".md").write_text(text)
    return text
