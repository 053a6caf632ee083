"""The layering of the package holds: the numerical core does no I/O and never imports the
adapters or applications, and the simulation bench never imports the estimators it is used to
check (ground truth must not be produced by the code under test)."""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

PKG = Path(__file__).resolve().parents[1] / "src" / "cathsense"

CORE = ("fiber", "curves", "registration", "shape", "contact", "tracker")
ADAPTERS_AND_APPS = ("io", "stream", "plot", "experiments", "cli", "sim")
#: Core modules the simulation bench may use: conventions and forward models, not estimators.
SIM_ALLOWED_CORE = ("cathsense.layout", "cathsense._checks", "cathsense.fiber")
SIM_FORBIDDEN = ("cathsense.shape", "cathsense.contact", "cathsense.registration",
                 "cathsense.curves", "cathsense.tracker")


def _imports(path: Path) -> set[str]:
    tree = ast.parse(path.read_text(), filename=str(path))
    names: set[str] = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            names.update(a.name for a in node.names)
        elif isinstance(node, ast.ImportFrom) and node.module and node.level == 0:
            names.add(node.module)
            names.update(f"{node.module}.{a.name}" for a in node.names)
    return names


def _modules(sub: str) -> list[Path]:
    return sorted((PKG / sub).rglob("*.py"))


@pytest.mark.parametrize("sub", CORE)
def test_core_never_imports_adapters(sub):
    bad = []
    for path in _modules(sub):
        for name in _imports(path):
            top = name.split(".")
            if top[0] == "cathsense" and len(top) > 1 and top[1] in ADAPTERS_AND_APPS:
                bad.append(f"{path.relative_to(PKG)} imports {name}")
    assert not bad, "core imports an adapter or application:\n" + "\n".join(bad)


@pytest.mark.parametrize("sub", CORE)
def test_core_does_no_file_or_socket_io(sub):
    forbidden = {"socket", "csv", "json", "tomllib", "tomli", "matplotlib", "threading"}
    bad = []
    for path in _modules(sub):
        for name in _imports(path):
            if name.split(".")[0] in forbidden:
                bad.append(f"{path.relative_to(PKG)} imports {name}")
    assert not bad, "core module does I/O:\n" + "\n".join(bad)


def test_simulation_bench_does_not_use_estimators():
    bad = []
    for path in _modules("sim"):
        for name in _imports(path):
            if any(name == f or name.startswith(f + ".") for f in SIM_FORBIDDEN):
                bad.append(f"{path.relative_to(PKG)} imports {name}")
    assert not bad, "simulation bench imports an estimator:\n" + "\n".join(bad)


def test_architecture_test_sees_the_package():
    """Guard against the checks above passing vacuously on an empty or moved tree."""
    assert len(_modules("fiber")) >= 2
    assert (PKG / "layout.py").exists()
