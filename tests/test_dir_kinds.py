"""Every command that writes a directory marks it with its kind (run.json): writing into a
directory another command made, or a reproduce run of another budget into an existing one,
is one line, exit 2 and nothing written, unless --force; the same kind and budget resumes."""

import json
from dataclasses import replace

from conftest import EASY_WORLD
from test_cli_messages import in_process

from berry_edge.experiments.reproduce import Budget, Policies, reproduce
from berry_edge.runio import RUN_FILE

TINY = Budget(maps=1, episodes=1, dies=1, learn_steps=(40, 60), learn_episodes=1,
              learning_starts=32)


def _sweep(grid, out, tiny_policy, *extra):
    return in_process(["sweep", grid, "--policies", tiny_policy, "--maps", "1", "--episodes",
                       "1", "--world", EASY_WORLD, "--workers", "1", "--out", str(out),
                       *extra])


def _snapshot(root):
    return {p.relative_to(root): p.read_bytes() for p in sorted(root.rglob("*"))
            if p.is_file()}


def _policies(tiny_policy):
    return Policies({"c3f2-classical": tiny_policy, "c3f2-berry": tiny_policy}, bundled=False)


def test_a_sweep_marks_its_directory_and_resumes_the_same_grid(tmp_path, tiny_policy):
    out = tmp_path / "rob"
    code, lines, _ = _sweep("robustness", out, tiny_policy)
    assert code == 0, lines
    assert json.loads((out / RUN_FILE).read_text())["command"] == "sweep robustness"
    tasks = sorted(p.name for p in (out / "tasks").iterdir())
    code, lines, _ = _sweep("robustness", out, tiny_policy)
    assert code == 0, lines
    assert sorted(p.name for p in (out / "tasks").iterdir()) == tasks


def test_a_sweep_into_another_grids_directory_is_refused(tmp_path, tiny_policy):
    out = tmp_path / "rob"
    assert _sweep("robustness", out, tiny_policy)[0] == 0
    before = _snapshot(out)
    code, lines, _ = _sweep("chips", out, tiny_policy)
    assert code == 2 and len(lines) == 1, lines
    assert "made by `berry-edge sweep robustness`" in lines[0] and "--force" in lines[0]
    assert _snapshot(out) == before


def test_a_sweep_into_a_learn_run_is_refused(tmp_path, tiny_policy):
    run = tmp_path / "learnrun"
    run.mkdir()
    (run / "config.json").write_text("{}")
    (run / RUN_FILE).write_text(json.dumps({"command": "learn", "config": {}}))
    before = _snapshot(run)
    code, lines, _ = _sweep("robustness", run, tiny_policy)
    assert code == 2 and len(lines) == 1, lines
    assert "made by `berry-edge learn`" in lines[0]
    assert _snapshot(run) == before
    code, lines, _ = _sweep("robustness", run, tiny_policy, "--force")
    assert code == 0, lines
    assert not (run / "config.json").exists()
    assert json.loads((run / RUN_FILE).read_text())["command"] == "sweep robustness"


def test_reproduce_into_a_sweep_directory_is_refused(tmp_path, tiny_policy):
    out = tmp_path / "rob"
    assert _sweep("robustness", out, tiny_policy)[0] == 0
    before = _snapshot(out)
    code, lines, _ = in_process(["reproduce", "robustness", "--maps", "1", "--out", str(out),
                                 "--no-progress", "--workers", "1"])
    assert code == 2 and len(lines) == 1, lines
    assert "made by `berry-edge sweep robustness`, not `berry-edge reproduce`" in lines[0]
    assert _snapshot(out) == before


def test_reproduce_of_another_budget_is_refused_unless_forced(tmp_path, tiny_policy):
    out = tmp_path / "paper"
    tables = ["robustness", "flight-chain"]
    reproduce(tables, TINY, out, workers=1, policies=_policies(tiny_policy), progress=False)
    tasks = _snapshot(out / "tasks")
    reproduce(tables, TINY, out, workers=1, policies=_policies(tiny_policy),
              progress=False)  # the same budget: continues, every task kept
    assert _snapshot(out / "tasks") == tasks
    before = _snapshot(out)
    code, lines, _ = in_process(["reproduce", "robustness", "--maps", "2", "--episodes", "1",
                                 "--out", str(out), "--no-progress", "--workers", "1"])
    assert code == 2 and len(lines) == 1, lines
    assert "another budget" in lines[0] and "2 maps x 1 missions" in lines[0], lines
    assert _snapshot(out) == before
    wider = replace(TINY, maps=2)
    reproduce(["robustness"], wider, out, workers=1, policies=_policies(tiny_policy),
              progress=False, force=True)
    assert not (out / "report.md").exists()  # no index of the old budget over new tables
    assert not (out / "flight-chain").exists()
    assert wider.label in (out / "robustness" / "report.md").read_text()
    after = _snapshot(out / "tasks")
    assert all(after[name] == data for name, data in tasks.items())  # task files reused


def test_reproduce_into_an_index_of_another_budget_made_before_run_json(tmp_path):
    out = tmp_path / "old"
    (out / "tasks").mkdir(parents=True)
    (out / "invocations.csv").write_text("finished_utc\n")
    label = Budget.smoke().label
    (out / "report.md").write_text(f"# title\n\n**{label}.**\n")
    before = _snapshot(out)
    code, lines, _ = in_process(["reproduce", "robustness", "--maps", "3", "--quick",
                                 "--out", str(out), "--no-progress", "--workers", "1"])
    assert code == 2 and len(lines) == 1, lines
    assert "another budget" in lines[0]
    assert _snapshot(out) == before


def test_a_non_berry_edge_directory_is_not_written_into(tmp_path, tiny_policy):
    mine = tmp_path / "mine"
    mine.mkdir()
    (mine / "notes.txt").write_text("keep me")
    code, lines, _ = _sweep("robustness", mine, tiny_policy)
    assert code == 2 and len(lines) == 1, lines
    assert "not made by `berry-edge sweep robustness`" in lines[0]
    assert [p.name for p in mine.iterdir()] == ["notes.txt"]
