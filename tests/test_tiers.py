"""The four tiers of the package (docs/design.md, "Tiers"): no import runs up a floor.

Every ``import`` and ``from ... import`` of every module (at module level or inside a
function) is read from the source with :mod:`ast`; an import of a module of a higher tier
than the importing one fails the test, as does a getattr/hasattr probe outside the
modules that own a duck-typed protocol.
"""
from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parent.parent / "needle_dolfinx"

#: Tier of each module, by its dotted name under the package (prefix match, longest wins).
TIERS = {
    "compat": 0, "stops": 0, "numerics": 0, "geometry": 0, "physics": 0, "beam": 0,
    "lcm": 1,
    "dynamics": 2,
    "scene": 3, "simulation": 3, "output": 3, "signals": 3, "plotting": 3, "cli": 3, "logs": 3,
    "calibration": 3, "inputs": 3, "resources": 3,
    "__main__": 3,
}
NAMES = {0: "core", 1: "lcm", 2: "integrators", 3: "application"}

#: getattr/hasattr stay where a protocol with optional members is defined (the tissue
#: forms' optional members, the user-file import of a form class, a calibration model's
#: optional members), for a library's version (gmsh/DOLFINx, tqdm) and, in the command
#: and the results folder, on the standard library's objects (signals, OS errors).
PROBES_ALLOWED = {"compat", "physics.forms", "physics.registry", "physics.layered", "geometry.regions",
                  "logs", "calibration",
                  "cli", "output", "plotting", "signals"}  # an exception's optional strerror/signal_name, signal names


def tier(module: str) -> int | None:
    best = None
    for prefix, t in TIERS.items():
        if module == prefix or module.startswith(prefix + "."):
            if best is None or len(prefix) > len(best[0]):
                best = (prefix, t)
    return None if best is None else best[1]


def modules() -> dict[str, Path]:
    out = {}
    for path in PKG.rglob("*.py"):
        rel = path.relative_to(PKG).with_suffix("")
        parts = [p for p in rel.parts if p != "__init__"]
        if parts:  # the package face (needle_dolfinx/__init__.py) re-exports every tier
            out[".".join(parts)] = path
    return out


def imports_of(path: Path, module: str) -> list[tuple[str, int]]:
    """(imported module under the package, line) for every import of the package."""
    tree = ast.parse(path.read_text(), str(path))
    pkg_parts = module.split(".")[:-1] if path.name != "__init__.py" else module.split(".")
    found = []
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for a in node.names:
                if a.name.startswith("needle_dolfinx."):
                    found.append((a.name[len("needle_dolfinx."):], node.lineno))
        elif isinstance(node, ast.ImportFrom):
            if node.level:  # relative
                base = pkg_parts[:len(pkg_parts) - node.level + 1]
                target = ".".join(base + ([node.module] if node.module else []))
            elif node.module and (node.module == "needle_dolfinx" or node.module.startswith("needle_dolfinx.")):
                target = node.module[len("needle_dolfinx"):].lstrip(".")
            else:
                continue
            if not target:  # from needle_dolfinx import x: x is the module
                found += [(a.name, node.lineno) for a in node.names]
            else:
                found.append((target, node.lineno))
    return found


def upward_imports() -> list[str]:
    bad = []
    for mod, path in modules().items():
        t = tier(mod)
        assert t is not None, f"module {mod} has no tier: add it to TIERS (and docs/design.md)"
        for target, line in imports_of(path, mod):
            u = tier(target)
            if u is not None and u > t:
                bad.append(f"{mod} ({NAMES[t]}) imports {target} ({NAMES[u]}) at line {line}")
    return bad


def probes() -> list[str]:
    bad = []
    for mod, path in modules().items():
        if any(mod == p or mod.startswith(p + ".") for p in PROBES_ALLOWED):
            continue
        for node in ast.walk(ast.parse(path.read_text())):
            if isinstance(node, ast.Call) and isinstance(node.func, ast.Name) \
                    and node.func.id in ("getattr", "hasattr"):
                bad.append(f"{mod}:{node.lineno} {node.func.id}")
    return bad


def test_no_import_runs_up_a_floor():
    bad = upward_imports()
    assert not bad, "\n".join(bad)


def test_no_attribute_probes_across_tiers():
    bad = probes()
    assert not bad, "\n".join(bad)


def test_the_check_sees_an_upward_import(tmp_path, monkeypatch):
    """The parser finds a function-level import of an upper tier (the check can fail)."""
    src = tmp_path / "probe_mod.py"
    src.write_text("def f():\n    from needle_dolfinx.dynamics import TissueDynamics\n"
                   "    import needle_dolfinx.simulation\n")
    found = imports_of(src, "physics.probe_mod")
    assert [t for t, _ in found] == ["dynamics", "simulation"]
    assert all(tier(t) > tier("physics.probe_mod") for t, _ in found)


@pytest.mark.parametrize("mod,expected", [("geometry.band", 0), ("lcm.method", 1),
                                          ("dynamics.linear", 2), ("simulation.builder", 3)])
def test_tier_names(mod, expected):
    assert tier(mod) == expected
