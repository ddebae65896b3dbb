"""Re-copy the interior algorithm into its Blender twin: ``python scripts/sync_interior_twin.py``.

``fullformer/geometry/interior.py`` is the reference; ``blender_scripts/score_interior.py`` carries verbatim
copies of the functions named in ``interior.TWIN_FUNCTIONS`` between its "twin: begin" / "twin: end" markers
(a Blender binary's Python has numpy but not the project). Run this after changing the algorithm;
``tests/test_interior.py`` fails until the copies match.
"""
from __future__ import annotations

import ast
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
MODULE = ROOT / "fullformer" / "geometry" / "interior.py"
TWIN = ROOT / "blender_scripts" / "score_interior.py"
BEGIN, END = "# " + "=" * 76 + " twin: begin", "# " + "=" * 76 + " twin: end"


def function_sources(path: Path) -> dict[str, str]:
    """{name: source} of the top-level functions of a Python file (decorators not included)."""
    src = path.read_text()
    lines = src.splitlines(keepends=True)
    return {n.name: "".join(lines[n.lineno - 1:n.end_lineno]) for n in ast.parse(src).body
            if isinstance(n, ast.FunctionDef)}


def twin_block() -> str:
    """The text between (and including) the twin markers, as the module says it should be."""
    sys.path.insert(0, str(ROOT))
    from fullformer.geometry import interior

    sources = function_sources(MODULE)
    body = "\n\n".join(sources[name] for name in interior.TWIN_FUNCTIONS)
    return (f"{BEGIN}\n# Verbatim copies of fullformer/geometry/interior.py (tests/test_interior.py compares the source;\n"
            f"# scripts/sync_interior_twin.py writes them).\n"
            f"SPLAT_SPACING = {interior.SPLAT_SPACING!r}  # lattice spacing in voxels (the module's SPLAT_SPACING)\n\n\n"
            f"{body}\n\n{END}")


def main() -> int:
    text = TWIN.read_text()
    a, b = text.index(BEGIN), text.index(END) + len(END)
    new = text[:a] + twin_block() + text[b:]
    if new != text:
        TWIN.write_text(new)
        print(f"updated {TWIN.relative_to(ROOT)}")
    else:
        print("twin already in sync")
    return 0


if __name__ == "__main__":
    raise SystemExit(main())
