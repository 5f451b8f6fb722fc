"""The smaller defects of issue 26 (item 8): each one line and exit 2, or the output it
should have been."""

import json

import pytest
from test_cli_messages import in_process


@pytest.fixture
def here(tmp_path, monkeypatch):
    monkeypatch.chdir(tmp_path)
    (tmp_path / "adir.yaml").mkdir()
    (tmp_path / "adir.npz").mkdir()
    return tmp_path


@pytest.mark.parametrize(("argv", "says"), [
    (["tune-vdd", "--chip", "chip2", "--policy", "c3f2-berry", "--die", "0", "--dies", "2"],
     "not allowed with argument"),
    (["tune-vdd", "--chip", "chip2", "--policy", "c3f2-berry", "--high", "5"],
     "give a --high in that range"),
    (["chip", "show", "./adir.yaml"], "'./adir.yaml' is a directory"),
    (["policy", "show", "./adir.npz"], "'./adir.npz' is a directory"),
    (["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--world", "./adir.yaml"],
     "'./adir.yaml' is a directory"),
    (["evaluate", "--policy", "c3f2-berry", "--ber", "0.01", "--out", ""], "empty path"),
    (["learn", "--out", ""], "empty path"),
    (["train", "--out", ""], "empty path"),
    (["sweep", "robustness", "--policies", "c3f2-berry", "--out", ""], "empty path"),
    (["reproduce", "robustness", "--out", ""], "empty path"),
    (["reproduce", "robustness", "--quick", "--maps", "0"], "--maps must be >= 1"),
    (["train", "--policy", "c9f9", "--out", "t2"], "unknown policy architecture 'c9f9'"),
])
def test_each_is_one_line_exit_2_and_writes_nothing(argv, says, here):
    code, lines, out = in_process(argv)
    assert code == 2 and len(lines) == 1, lines
    assert says in lines[0], lines
    assert "file not found" not in lines[0]
    assert out == "", "no banner or output before the error"
    assert sorted(p.name for p in here.iterdir()) == ["adir.npz", "adir.yaml"]


def test_policy_show_prints_the_policys_own_name():
    code, _, out = in_process(["policy", "show", "c3f2-berry"])
    assert code == 0
    assert out.splitlines()[0] == "policy c3f2-berry (architecture c3f2)"


def test_chip_show_in_volts_gives_a_rounded_vdd_rel():
    code, _, out = in_process(["chip", "show", "chip2", "--vdd", "0.49V", "--json"])
    assert code == 0
    assert json.loads(out)["vdd_rel"] == 0.7 and '"vdd_rel": 0.7,' in out


def test_learning_png_labels_the_energy_it_plots(tmp_path, monkeypatch):
    import matplotlib.figure

    from berry_edge.rl.plots import plot_on_device

    (tmp_path / "metrics.csv").write_text(
        "episode,env_step,success,learning_energy_J\n0,100,0,115.7\n1,200,1,226.7\n")
    labels: list[str] = []
    save = matplotlib.figure.Figure.savefig

    def spy(fig, *args, **kwargs):
        labels.extend(ax.get_ylabel() for ax in fig.axes)
        return save(fig, *args, **kwargs)

    monkeypatch.setattr(matplotlib.figure.Figure, "savefig", spy)
    plot_on_device(tmp_path)
    assert (tmp_path / "learning.png").is_file()
    assert "learning energy (J)" not in labels
    assert any("flight" in label and "cumulative" in label for label in labels), labels


def test_the_on_device_figure_legend_gives_the_steps_the_runs_took(tmp_path, monkeypatch):
    from types import SimpleNamespace

    from berry_edge.experiments.reproduce import figures

    def run(steps: int) -> dict:
        return {"curve": [[100, 0], [steps, 1]],
                "report": {"rows": [{"mode": "on_device_berry", "learning_steps": steps},
                                    {"mode": "offline_berry", "learning_steps": 0}]}}

    res = SimpleNamespace(budget=SimpleNamespace(label="quick"), learned={
        "4000 steps @0.70 die 0": run(400), "4000 steps @0.70 die 1": run(400),
        "6000 steps @0.70 die 0": run(600)})
    saved = []
    monkeypatch.setattr(figures, "_save", lambda fig, path: saved.append(fig) or path)
    figures.on_device(res, [], tmp_path)
    legend = [t.get_text() for t in saved[0].axes[0].get_legend().get_texts()]
    assert legend == ["400 steps (paper: 4000 steps), 2 dies",
                      "600 steps (paper: 6000 steps), 1 die"]


@pytest.mark.parametrize("command", ["evaluate", "sweep", "tune-vdd", "learn", "train"])
def test_world_uav_and_seed_have_help_with_their_default(command):
    from berry_edge.cli import build_parser

    parser = build_parser()._subparsers._group_actions[0].choices[command]
    actions = {a.option_strings[0]: a for a in parser._actions if a.option_strings}
    checked = [flag for flag in ("--world", "--uav", "--seed") if flag in actions]
    assert {"--world", "--uav"} <= set(checked)
    text = " ".join(parser.format_help().split())
    for flag in checked:
        action = actions[flag]
        assert action.help, flag
        assert f"(default {action.default})" in " ".join((action.help % vars(action)).split())
    assert "(default medium)" in text and "(default crazyflie)" in text


def _tune_report(lowest, verdicts):
    report = {"policy": "c3f2-berry", "chip": "chip2", "die": 0, "target": ">= 85%",
              "threshold": 0.776, "reference_success_rate": 0.9, "reference_ci": [0.88, 0.93],
              "confidence": 0.95, "lowest_vdd_rel": lowest, "next_lower_vdd_rel": None,
              "probes": [{"verdict": v} for v in verdicts], "evaluations": len(verdicts),
              "missions_flown": 700}
    if lowest is not None:
        report |= {"verdict": verdicts[-1], "success_rate": 0.8, "success_ci": [0.7, 0.86],
                   "ber": 0.05, "energy_savings_vs_nominal": 4.5, "flight_energy_J": 63.0,
                   "missions_per_battery": 43.0}
    return report


def test_tune_vdd_wording_is_consistent_and_grammatical():
    from berry_edge.cli.evaluate import format_dies_summary, format_tune

    undecided = format_tune(_tune_report(0.67, ["meets", "misses", "meets (undecided)"]))
    assert "(undecided)" not in undecided and "voltages decided" not in undecided
    assert "meets on the point estimate, undecided at --max-missions" in undecided
    assert "3 voltages searched (2 decided, 1 undecided at --max-missions)" in undecided
    decided = format_tune(_tune_report(0.67, ["meets", "misses", "meets"]))
    assert "(meets; success" in decided and "3 voltages decided, 700 missions flown" in decided

    assert "nowhere" not in format_dies_summary([_tune_report(0.67, ["meets"])] * 2)
    assert format_dies_summary([_tune_report(0.67, ["meets"]), _tune_report(0.7, ["meets"])]) \
        == ("over 2 dies: lowest voltage 0.67 to 0.7 Vmin (every die meets the target "
            "somewhere on the grid)")
    assert format_dies_summary([_tune_report(0.67, ["meets"]), _tune_report(None, ["misses"])]) \
        .endswith("(no voltage of the grid meets the target on 1 of the 2 dies)")
    assert format_dies_summary([_tune_report(None, ["misses"])] * 2) \
        == "over 2 dies: no voltage of the grid meets the target on any die"


def test_evaluate_ber_says_where_its_voltage_and_savings_come_from(capsys):
    from conftest import EASY_WORLD

    from berry_edge import cli

    argv = ["evaluate", "--policy", "c3f2-berry", "--maps", "1", "--episodes", "1",
            "--workers", "1", "--world", EASY_WORLD]
    assert cli.main([*argv, "--ber", "0.01"]) == 0
    out = capsys.readouterr().out
    vdd = next(line.split()[1] for line in out.splitlines() if line.split()[:1] == ["vdd_rel"])
    assert (f"note: with --ber the flight chain runs at {vdd} Vmin, where chip1's BER curve "
            "reaches p = 0.01") in out
    assert cli.main([*argv, "--ber", "0.01", "--json"]) == 0
    assert "note:" not in capsys.readouterr().out  # JSON stays one object
    assert cli.main([*argv, "--chip", "chip2", "--vdd", "0.70"]) == 0
    assert "note:" not in capsys.readouterr().out


def test_no_keep_checkpoint_drops_only_finished_dies_checkpoints(tmp_path):
    from berry_edge.cli.learn import drop_checkpoints
    from berry_edge.rl.config import LearnConfig

    for die, files in ((0, ("report.json", "table.txt", "state.npz")), (1, ("state.npz",))):
        (tmp_path / f"die-{die}").mkdir()
        for name in files:
            (tmp_path / f"die-{die}" / name).write_text("x")
    dropped = drop_checkpoints(tmp_path, LearnConfig(dies=2))
    assert dropped == [tmp_path / "die-0" / "state.npz"]
    assert not dropped[0].exists()
    assert (tmp_path / "die-1" / "state.npz").is_file()  # unfinished: its checkpoint stays
