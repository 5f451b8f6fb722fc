"""One exit-code rule for a failing file system (docs/running.md, exit codes): a read-only
--out and a full disk are one line and exit 2, like bad input, and nothing is left behind."""

import errno
from pathlib import Path

import pytest
from conftest import EASY_WORLD
from test_cli_messages import in_process

import berry_edge.cli.evaluate as evaluate_cli

READ_ONLY = "/proc/berry-edge-test"
"""Not writable even for root (os.access would say yes to root on a read-only mount)."""


@pytest.mark.parametrize("argv", [
    ["sweep", "robustness", "--policies", "POLICY", "--maps", "1", "--episodes", "1",
     "--world", EASY_WORLD, "--workers", "1", "--out", f"{READ_ONLY}/sweep"],
    ["reproduce", "robustness", "--maps", "1", "--no-progress", "--out", f"{READ_ONLY}/p"],
    ["train", "--steps", "10", "--no-progress", "--out", f"{READ_ONLY}/t"],
    ["learn", "--steps", "10", "--no-progress", "--out", f"{READ_ONLY}/l"],
])
def test_a_read_only_out_is_one_line_exit_2(argv, tiny_policy):
    argv = [tiny_policy if a == "POLICY" else a for a in argv]
    code, lines, _ = in_process(argv)
    assert code == 2 and len(lines) == 1, lines
    assert lines[0].startswith("berry-edge: error: ") and "/proc" in lines[0], lines
    assert "writable" in lines[0] or "cannot create" in lines[0], lines
    assert not Path(READ_ONLY).exists()


def test_a_full_disk_is_one_line_exit_2(monkeypatch, tmp_path):
    def full(args):
        raise OSError(errno.ENOSPC, "No space left on device", str(tmp_path / "rows.csv"))

    monkeypatch.setattr(evaluate_cli, "_evaluate", full)
    code, lines, _ = in_process(["evaluate", "--policy", "c3f2-berry", "--ber", "0.01"])
    assert code == 2 and len(lines) == 1, lines
    assert "No space left on device" in lines[0] and "rows.csv" in lines[0]


def test_the_docs_state_the_rule_once():
    root = Path(__file__).resolve().parent.parent
    readme, running = ((root / name).read_text() for name in ("README.md", "docs/running.md"))
    for text in (readme, running):
        flat = " ".join(text.split())
        assert "exit 3" not in flat and "exit code 3" not in flat
    assert "exit code 2, and so is a failing file system" in " ".join(running.split())
    assert "exit code 2" in readme and "docs/running.md" in readme
