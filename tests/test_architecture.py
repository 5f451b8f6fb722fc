"""The house rules of the code base, checked by walking every module's imports.

Imports run one way: cli -> experiments -> rl -> accelerator -> (nn, nav) -> hw, with the
shared base modules (constants, errors, resources, schema, runio, stats, reference, ...)
below all of them; argparse lives only in the CLI package; torch and stable_baselines3 only
in the policy importer. Function-level imports count too.
"""

from __future__ import annotations

import ast
from pathlib import Path

import pytest

import berry_edge

PACKAGE = Path(berry_edge.__file__).parent
RANK = {"hw": 1, "nn": 2, "nav": 2, "accelerator": 3, "rl": 4, "experiments": 5, "cli": 6}
"""A package may import from packages of a lower rank (and from itself); nn and nav sit side
by side and do not import each other. Anything else under berry_edge is a base module."""
BASE_RANK = 0


def _area(module: str) -> str:
    """'berry_edge.hw.sram' -> 'hw'; '' for a base module ('berry_edge.errors')."""
    parts = module.split(".")
    return parts[1] if len(parts) > 1 and parts[1] in RANK else ""


def _rank(area: str) -> int:
    return RANK.get(area, BASE_RANK)


def _modules() -> dict[str, Path]:
    out = {}
    for path in sorted(PACKAGE.rglob("*.py")):
        rel = path.relative_to(PACKAGE.parent).with_suffix("")
        parts = list(rel.parts)
        if parts[-1] == "__init__":
            parts.pop()
        out[".".join(parts)] = path
    return out


def _imports(path: Path) -> set[str]:
    """Every module name imported anywhere in the file (absolute imports only)."""
    names = set()
    for node in ast.walk(ast.parse(path.read_text(), str(path))):
        if isinstance(node, ast.Import):
            names.update(alias.name for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            assert node.level == 0, f"{path}: use absolute imports"
            names.add(node.module or "")
    return names


MODULES = _modules()
OPTIONAL = {"torch", "stable_baselines3"}
"""The `sb3` extra's libraries, which only the policy importer may use (imported inside its
functions), so that the rest of the package runs without them."""
IMPORTER = "berry_edge.experiments.policy_import"


def _violations(modules: dict[str, set[str]]) -> list[str]:
    bad = []
    for module, imported in modules.items():
        area = _area(module)
        for name in imported:
            if name.split(".")[0] == "argparse" and area != "cli":
                bad.append(f"{module} imports argparse outside berry_edge.cli")
            if name.split(".")[0] in OPTIONAL and module != IMPORTER:
                bad.append(f"{module} imports {name} (an optional extra: only {IMPORTER})")
            if not name.startswith("berry_edge."):
                continue
            target = _area(name)
            if target == area or target == "":
                continue
            if _rank(target) >= _rank(area):
                bad.append(f"{module} imports {name} ({area} may not depend on {target})")
    return bad


def test_every_package_is_ranked():
    packages = {p.parent.name for p in PACKAGE.glob("*/__init__.py")}
    assert packages - {"reference"} == set(RANK)


def test_imports_run_one_way_and_argparse_only_in_the_cli():
    found = {m: _imports(p) for m, p in MODULES.items()}
    assert _violations(found) == []


@pytest.mark.parametrize("module, imported, message", [
    ("berry_edge.hw.sram", {"berry_edge.nn.network"}, "hw may not depend on nn"),
    ("berry_edge.rl.ondevice", {"berry_edge.experiments.evaluate"},
     "rl may not depend on experiments"),
    ("berry_edge.nn.summary", {"berry_edge.nav.env"}, "nn may not depend on nav"),
    ("berry_edge.rl.train", {"argparse"}, "argparse outside berry_edge.cli"),
    ("berry_edge.runio", {"berry_edge.rl.config"}, "may not depend on rl"),
    ("berry_edge.nn.summary", {"torch.nn"}, "an optional extra"),
])
def test_the_checker_catches_a_violation(module, imported, message):
    """The rules above would fail on the walls the review found in the wrong place."""
    (violation,) = _violations({module: imported})
    assert message in violation

