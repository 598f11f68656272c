"""The shape of the house: no function of the application tier is longer than :data:`LIMIT`
lines (read with ast), at most 10 modules at the top, short module headers:
the application is what a new maintainer opens first (docs/design.md, "Tiers")."""
from __future__ import annotations

import ast
from pathlib import Path

PKG = Path(__file__).resolve().parent.parent / "needle_dolfinx"
#: The application tier's modules and packages (tests/test_tiers.py's tier 3).
APPLICATION = ("scene", "simulation", "output", "calibration", "plotting.py", "cli.py", "logs.py",
               "recording.py", "signals.py", "__main__.py")
LIMIT = 80


def long_functions(limit: int = LIMIT) -> list[str]:
    found = []
    for name in APPLICATION:
        root = PKG / name
        for path in ([root] if root.is_file() else sorted(root.rglob("*.py"))):
            for node in ast.walk(ast.parse(path.read_text(), str(path))):
                if isinstance(node, (ast.FunctionDef, ast.AsyncFunctionDef)):
                    n = node.end_lineno - node.lineno + 1
                    if n > limit:
                        found.append(f"{path.relative_to(PKG)}:{node.lineno} {node.name}: {n} lines")
    return found


def test_no_function_of_the_application_tier_over_80_lines():
    assert not long_functions(), "\n".join(long_functions())


def test_the_check_sees_a_long_function():
    assert long_functions(limit=5)  # the limit is what makes it pass, not an empty walk


def test_the_package_top_holds_at_most_10_modules_and_the_results_folder_500_lines():
    top = sorted(p.name for p in PKG.glob("*.py"))
    assert len(top) <= 10, top
    for path in (PKG / "output").glob("*.py"):
        assert len(path.read_text().splitlines()) <= 500, path.name


def test_module_headers_are_short():
    """3-8 lines: what and why; the design notes go to docs/design.md."""
    long = []
    for path in sorted(PKG.rglob("*.py")):
        doc = ast.get_docstring(ast.parse(path.read_text()), clean=False)
        n = len(doc.strip().splitlines()) if doc else 0
        if n > 8 or (n == 0 and path.name != "__main__.py" and path.stat().st_size > 200):
            long.append(f"{path.relative_to(PKG)}: {n} lines")
    assert not long, "\n".join(long)
