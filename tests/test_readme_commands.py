"""The README's commands and Python snippets work as written.

Every `berry-edge ...` command in the README's code blocks parses with the real command line
(flags, choices and values as printed), and the cheap ones run; the "From Python" blocks run
as printed, with the few names they leave to the reader (`data`, `obs`, `dq`) defined first.
The main job itself runs in tests/test_pinned_numbers.py and the CI's README check; the
paper-budget `reproduce` is hours, so it is parsed, not run.
"""

from __future__ import annotations

import re
import shlex
from pathlib import Path

import numpy as np
import pytest

from berry_edge.cli import build_parser, main

README = Path(__file__).resolve().parent.parent / "README.md"
BLOCK = re.compile(r"```(\w*)\n(.*?)```", re.S)

CHEAP = ("chip show", "chip list", "policy show", "flight")
"""Subcommands fast enough (well under a second once imported) to run as well as parse."""


def blocks(kind: str) -> list[str]:
    return [body for lang, body in BLOCK.findall(README.read_text()) if lang == kind]


def commands() -> list[str]:
    """Each `berry-edge ...` invocation of a shell or console block, without its comment."""
    found = []
    for body in blocks("bash") + blocks("console"):
        for line in body.splitlines():
            line = line.removeprefix("$ ")
            for part in line.split("&&"):
                part = part.split("  #")[0].strip()
                if part.startswith("berry-edge "):
                    found.append(part)
    return found


def test_the_readme_has_commands_and_snippets():
    assert any(c.startswith("berry-edge learn --chip chip2 --vdd 0.70") for c in commands())
    assert any(c.startswith("berry-edge reproduce all") for c in commands())
    assert len(blocks("python")) >= 2


@pytest.mark.parametrize("command", commands())
def test_each_readme_command_parses_as_written(command, tmp_path, monkeypatch, capsys):
    argv = shlex.split(command)[1:]
    build_parser().parse_args(argv)  # exits with 2 on an unknown flag or a bad value
    if " ".join(argv[:2]) in CHEAP or argv[0] in CHEAP:
        monkeypatch.chdir(tmp_path)
        assert main(argv) == 0, capsys.readouterr().err


@pytest.mark.parametrize("index", range(len(blocks("python"))))
def test_each_readme_python_block_runs(index):
    rng = np.random.default_rng(0)
    given = {
        "data": rng.integers(0, 256, 4096, dtype=np.uint8),
        "obs": {"depth": rng.random((2, 1, 48, 48), dtype=np.float32),
                "goal": rng.random((2, 4), dtype=np.float32)},
        "dq": rng.standard_normal((2, 25)).astype(np.float32),
    }
    exec(compile(blocks("python")[index], f"README.md python block {index}", "exec"), given)
