"""Imports run one way: cli -> experiments -> rl -> accelerator -> (nn, nav) -> hw, and only
the cli package parses arguments."""

import ast
from pathlib import Path

import berry_edge

PACKAGE = Path(berry_edge.__file__).parent
LAYERS = {"hw": 0, "nn": 1, "nav": 1, "accelerator": 2, "rl": 3, "experiments": 4, "cli": 5}
"""Top-level modules (errors, runio, blas, ...) are below every layer."""
CHECKED = ("nn", "nav", "accelerator", "rl", "experiments", "cli")
"""hw is not checked yet: hw/accelerator.py still imports nn."""


def _imports(path: Path) -> set[str]:
    names = set()
    for node in ast.walk(ast.parse(path.read_text())):
        if isinstance(node, ast.Import):
            names |= {alias.name for alias in node.names}
        elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
            names.add(node.module)
    return names


def _modules(package: str) -> list[Path]:
    return sorted((PACKAGE / package).rglob("*.py"))


def test_no_package_imports_a_higher_layer_or_a_sibling():
    wrong = []
    for package in CHECKED:
        for path in _modules(package):
            for name in _imports(path):
                parts = name.split(".")
                if parts[0] != "berry_edge" or len(parts) < 2 or parts[1] not in LAYERS:
                    continue
                if parts[1] != package and LAYERS[parts[1]] >= LAYERS[package]:
                    wrong.append(f"{path.relative_to(PACKAGE)} imports {name}")
    assert not wrong, wrong


def test_only_the_cli_parses_arguments():
    users = [str(path.relative_to(PACKAGE)) for path in sorted(PACKAGE.rglob("*.py"))
             if "argparse" in _imports(path)]
    assert users and all(u.startswith("cli/") for u in users), users
