"""The layers of CONTRIBUTING.md: each package imports only the packages below it."""

from __future__ import annotations

import ast

import pytest
from support.processes import ROOT

BELOW: dict[str, set[str]] = {
    "interfaces": set(),
    "runtime": {"interfaces"},
    "controller": {"interfaces", "runtime"},
    "drivers": {"interfaces", "runtime"},
    "sim": {"interfaces", "runtime", "controller", "drivers"},
    "bench": {"interfaces", "runtime", "controller", "drivers", "sim"},
    "sspql": {"interfaces", "runtime", "controller", "drivers", "sim", "bench"},
}
"""Package -> the packages of ours it may import (CONTRIBUTING.md, "Layers")."""


def ours_imported(package: str) -> dict[str, set[str]]:
    """Module file (relative to the checkout) -> the other packages of ours it imports,
    at the top or inside a function."""
    found: dict[str, set[str]] = {}
    for path in sorted((ROOT / package).rglob("*.py")):
        names: set[str] = set()
        for node in ast.walk(ast.parse(path.read_text(), str(path))):
            if isinstance(node, ast.Import):
                names.update(alias.name.split(".")[0] for alias in node.names)
            elif isinstance(node, ast.ImportFrom) and node.level == 0 and node.module:
                names.add(node.module.split(".")[0])
        found[str(path.relative_to(ROOT))] = (names & set(BELOW)) - {package}
    return found


@pytest.mark.parametrize("package", sorted(BELOW))
def test_a_package_imports_only_the_layers_below_it(package: str) -> None:
    modules = ours_imported(package)
    assert modules, f"no modules found in {package}/"
    wrong = {module: sorted(names - BELOW[package]) for module, names in modules.items()
             if names - BELOW[package]}
    assert not wrong, f"{package}/ may import only {sorted(BELOW[package])}: {wrong}"
