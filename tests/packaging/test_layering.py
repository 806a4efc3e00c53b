"""Layering of the core library: the simulator (`sim/`) and the training environment (`envs/`)
import nothing from the mismatch tool (`mismatch/`), which is built on them. The overlay is a set
of simulator parameters and lives in `sim/overlay.py`. Read with ast, imports inside functions too."""
import ast
from pathlib import Path

import pytest

CORE = Path(__file__).resolve().parents[2] / "ros2_ws/src/tactile_iht/tactile_iht"


def imported_modules(path: Path) -> set[str]:
    """Absolute dotted names of every module the file imports (relative imports resolved)."""
    package = ["tactile_iht", *path.relative_to(CORE).parent.parts]
    out = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            out |= {a.name for a in node.names}
        elif isinstance(node, ast.ImportFrom):
            base = package[:len(package) - node.level + 1] if node.level else []
            mod = ".".join([*base, node.module] if node.module else base)
            out.add(mod)
            out |= {f"{mod}.{a.name}" for a in node.names}
    return out


@pytest.mark.parametrize("layer", ["sim", "envs"])
def test_layer_imports_nothing_from_the_mismatch_tool(layer):
    bad = {str(p.relative_to(CORE)): sorted(m for m in imported_modules(p) if m.startswith("tactile_iht.mismatch"))
           for p in (CORE / layer).rglob("*.py")}
    assert not any(bad.values()), {k: v for k, v in bad.items() if v}


def test_the_check_sees_a_relative_import(tmp_path):
    f = CORE / "sim" / "_layering_probe.py"
    try:
        f.write_text("def g():\n    from ..mismatch.model import play\n")
        assert "tactile_iht.mismatch.model" in imported_modules(f)
    finally:
        f.unlink()
