"""Fuzzing the command line: generated argument vectors for every subcommand, and damaged
YAML and .npz inputs, give exit 0 or 2 and never a traceback.

The CLI runs in-process (`berry_edge.cli.main`). Once a command has checked its input and
would start its long work (flying missions, the training or learning loop) it is stopped
there (`WouldRun`): what is fuzzed is everything a user's input reaches before that.

Budget: the `fuzz-ci` profile (fixed seed, a few hundred cases, the default);
`BERRY_FUZZ_PROFILE=fuzz-long` runs 20x as many cases with a fresh random seed.
"""

from __future__ import annotations

import argparse
import contextlib
import io
import itertools
import os
import traceback
import zipfile
from pathlib import Path

import numpy as np
import pytest
import yaml
from conftest import TINY_ARCH
from hypothesis import HealthCheck, given, settings
from hypothesis import strategies as st

from berry_edge import cli
from berry_edge.errors import BerryError
from berry_edge.nn.checkpoint import load_checkpoint, save_checkpoint
from berry_edge.nn.network import Network
from berry_edge.resources import data_dir

settings.register_profile("fuzz-ci", max_examples=300, derandomize=True, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
settings.register_profile("fuzz-long", max_examples=6000, deadline=None,
                          suppress_health_check=[HealthCheck.too_slow])
FUZZ = settings.get_profile(os.environ.get("BERRY_FUZZ_PROFILE", "fuzz-ci"))


class WouldRun(BaseException):
    """The command accepted its input and is about to do its long work."""


def _would_run(*args, **kwargs):
    raise WouldRun


@pytest.fixture(scope="module")
def sandbox(tmp_path_factory):
    """A working directory with every kind of odd file, and the long work stubbed out."""
    root = tmp_path_factory.mktemp("fuzz")
    files = _odd_files(root)
    mp = pytest.MonkeyPatch()
    mp.chdir(root)
    for target in ("berry_edge.experiments.evaluate.run_tasks",
                   "berry_edge.experiments.sweep.run_tasks",
                   "berry_edge.experiments.tune.run_tasks",
                   "berry_edge.experiments.reproduce.runner.run_tasks",
                   "berry_edge.experiments.ecc_range.ecc_range",
                   "berry_edge.experiments.learning.learning_loop",
                   "berry_edge.experiments.train.Lockstep"):
        mp.setattr(target, _would_run)
    yield root, files
    mp.undo()


def _odd_files(root: Path) -> dict[str, str]:
    policy = root / "tiny.npz"
    save_checkpoint(policy, Network(TINY_ARCH, seed=0).astype(np.float32))
    blob = policy.read_bytes()
    (root / "truncated.npz").write_bytes(blob[: len(blob) // 2])
    flipped = bytearray(blob)
    flipped[len(blob) // 3] ^= 0x10
    (root / "flipped.npz").write_bytes(bytes(flipped))
    (root / "text.npz").write_text("not a policy\n")
    (root / "empty.yaml").write_text("")
    (root / "list.yaml").write_text("- 1\n- 2\n")
    (root / "broken.yaml").write_text("name: [unclosed\n")
    (root / "binary.yaml").write_bytes(bytes(range(256)))
    (root / "a_dir.npz").mkdir()
    (root / "a_dir.yaml").mkdir()
    (root / "full").mkdir()
    (root / "full" / "x").write_text("x")
    names = ["tiny.npz", "truncated.npz", "flipped.npz", "text.npz", "empty.yaml",
             "list.yaml", "broken.yaml", "binary.yaml", "a_dir.npz", "a_dir.yaml", "full"]
    return {n: str(root / n) for n in names}


NUMBERS = ["-1", "0", "-0", "1", "nan", "NaN", "inf", "-inf", "1e308", "-1e308", "1e-320",
           "99999999999999999999", "-99999999999999999999", "4294967296", "2**63", "0x10",
           "1_000", "1.5", "", " ", "abc", "--", "0.70", "0.49V", "nominal", "5", "1e6",
           "\u0661\u0662"]
PATHS = ["", ".", "/", "/dev/null", "/proc/x/y", "/proc/x/a.png", "missing.npz",
         "missing.yaml", "missing/dir/x", "sub dir/with space", "ünïcode.npz", "-x", "full",
         "a_dir.npz", "a_dir.yaml", "tiny.npz", "truncated.npz", "flipped.npz", "text.npz",
         "empty.yaml", "list.yaml", "broken.yaml", "binary.yaml", "a.png", "a.xyz"]
NAMES = ["chip1", "chip2", "chip9", "medium", "dense", "crazyflie", "tello", "c3f2",
         "c5f4", "c3f2-berry", "c3f2-classical", "robustness", "berry", "classical", "ws",
         "weights", "all", "zero", "raw", "tcp://127.0.0.1:1"]
SETS = ["lr=nan", "lr=-1", "buffer_size=0", "buffer_size=99999999999999", "gamma=2",
        "batch_size=-3", "n_step=0", "eval_every=0", "num_envs=0", "learning_starts=-5",
        "nope=1", "lr", "=", "epsilon_start=nan", "huber_delta=-1", "max_grad_norm=nan",
        "target_update=1e3", "weight_clip_std=none", "train_frequency=99999999999"]

VALUES = st.one_of(st.sampled_from(NUMBERS), st.sampled_from(PATHS), st.sampled_from(NAMES),
                   st.integers(-10**20, 10**20).map(str),
                   st.floats(allow_nan=True, allow_infinity=True).map(repr),
                   st.text(max_size=6))

BASE = {  # a valid, quick invocation of each subcommand, which the fuzz then changes
    ("chip", "list"): [],
    ("chip", "show"): ["chip2"],
    ("chip", "ecc"): ["chip2", "--dies", "1", "--words", "64", "--vdd", "0.70"],
    ("policy", "show"): ["c3f2"],
    ("policy", "import"): ["tiny.npz", "--layers", "flatten,concat,linear", "--missions", "0",
                           "--out", "OUT.npz"],
    ("flight",): [],
    ("world", "show"): ["medium"],
    ("train",): ["--steps", "64", "--no-progress", "--out", "OUT"],
    ("learn",): ["--steps", "64", "--episodes", "1", "--no-progress", "--out", "OUT"],
    ("evaluate",): ["--policy", "c3f2-berry", "--ber", "0.01", "--maps", "1", "--episodes",
                    "1", "--workers", "1"],
    ("sweep",): ["robustness", "--policies", "c3f2-berry", "--maps", "1", "--episodes", "1",
                 "--workers", "1", "--out", "OUT"],
    ("tune-vdd",): ["--chip", "chip2", "--policy", "c3f2-berry", "--workers", "1"],
    ("reproduce",): ["robustness", "--quick", "--workers", "1", "--no-progress", "--out",
                     "OUT"],
}


def _subparsers() -> dict[tuple[str, ...], argparse.ArgumentParser]:
    found = {}

    def walk(parser, prefix):
        subs = [a for a in parser._actions if isinstance(a, argparse._SubParsersAction)]
        if not subs:
            found[prefix] = parser
        for sub in subs:
            for name, child in sub.choices.items():
                walk(child, (*prefix, name))

    walk(cli.build_parser(), ())
    return found


SUBCOMMANDS = _subparsers()
OUT_COUNTER = itertools.count()


def test_every_subcommand_is_fuzzed():
    assert set(SUBCOMMANDS) == set(BASE)


@st.composite
def argument_vectors(draw) -> list[str]:
    command = draw(st.sampled_from(sorted(SUBCOMMANDS)))
    parser = SUBCOMMANDS[command]
    options = [a for a in parser._actions if a.option_strings and a.dest != "help"]
    argv = list(BASE[command])
    positionals = [a for a in parser._actions if not a.option_strings]
    if positionals and argv and not argv[0].startswith("-") and draw(st.booleans()):
        argv[0] = draw(VALUES)  # the chip, policy, world or grid itself
    changes = draw(st.lists(st.sampled_from(options), max_size=3, unique_by=id)) if options else []
    for action in changes:
        flag = action.option_strings[-1]
        if action.nargs == 0:
            argv.append(flag)
        elif action.dest == "set":
            argv += [flag, draw(st.sampled_from(SETS))]
        else:
            values = draw(st.lists(VALUES, min_size=1, max_size=2 if action.nargs else 1))
            argv += [flag, *values]
    out = f"out{next(OUT_COUNTER)}"
    return [*command, *(a.replace("OUT", out) if a.startswith("OUT") else a for a in argv)]


def run_cli(argv: list[str]) -> tuple[int | str, str]:
    """(exit code or 'would run', stderr) of one in-process invocation."""
    err = io.StringIO()
    with contextlib.redirect_stderr(err), contextlib.redirect_stdout(io.StringIO()):
        try:
            code: int | str = cli.main(argv)
        except SystemExit as exc:
            code = exc.code if isinstance(exc.code, int) else 2
        except WouldRun:
            code = "would run"
        except Exception:
            return "raised", traceback.format_exc()
    return code, err.getvalue()


@pytest.mark.slow
@FUZZ
@given(argv=argument_vectors())
def test_fuzzed_arguments_exit_0_or_2_without_traceback(sandbox, argv):
    if "--force" in argv:  # never let a generated path be emptied
        argv = [a for a in argv if a != "--force"]
    code, err = run_cli(argv)
    assert code in (0, 2, "would run"), f"{argv}: exit {code}\n{err}"
    assert "Traceback" not in err and "Exception ignored" not in err, f"{argv}\n{err}"
    if code == 2:
        message = [line for line in err.splitlines() if line.strip()]
        assert len(message) == 1 and message[0].startswith("berry-edge: error: "), (argv, err)


# -- damaged data files -------------------------------------------------------------------

YAML_KINDS = {"chips": "chip2.yaml", "sim/worlds": "medium.yaml", "sim/uavs": "crazyflie.yaml"}
ODD_VALUES = st.one_of(st.none(), st.booleans(), st.integers(-10**30, 10**30),
                       st.floats(allow_nan=True, allow_infinity=True), st.text(max_size=8),
                       st.lists(st.integers(-3, 3), max_size=3),
                       st.dictionaries(st.text(max_size=3), st.integers(), max_size=2))


def _load_yaml_kind(kind: str, path: Path) -> None:
    from berry_edge.hw.chip import Chip
    from berry_edge.nav.flight import Airframe
    from berry_edge.nav.world import World

    {"chips": Chip.load, "sim/worlds": World.load, "sim/uavs": Airframe.load}[kind](path)


def _replace_somewhere(data, path_choice: int, value):
    """`data` with the `path_choice`-th node (depth first) replaced by `value`."""
    nodes = []

    def walk(node, parent, key):
        nodes.append((parent, key))
        if isinstance(node, dict):
            for k, v in node.items():
                walk(v, node, k)
        elif isinstance(node, list):
            for i, v in enumerate(node):
                walk(v, node, i)

    walk(data, None, None)
    parent, key = nodes[path_choice % len(nodes)]
    if parent is None:
        return value
    parent[key] = value
    return data


@FUZZ
@given(kind=st.sampled_from(sorted(YAML_KINDS)), how=st.sampled_from(["truncate", "flip",
                                                                      "retype"]),
       where=st.integers(0, 10**6), bit=st.integers(0, 7), value=ODD_VALUES)
def test_damaged_yaml_is_loaded_or_one_clear_error(tmp_path_factory, kind, how, where, bit,
                                                   value):
    text = (data_dir(kind) / YAML_KINDS[kind]).read_bytes()
    if how == "truncate":
        damaged = text[: where % len(text)]
    elif how == "flip":
        buf = bytearray(text)
        buf[where % len(buf)] ^= 1 << bit
        damaged = bytes(buf)
    else:
        data = _replace_somewhere(yaml.safe_load(text), where, value)
        damaged = yaml.safe_dump(data).encode()
    path = tmp_path_factory.mktemp("yaml") / YAML_KINDS[kind]
    path.write_bytes(damaged)
    try:
        _load_yaml_kind(kind, path)
    except BerryError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), str(exc)


@pytest.fixture(scope="module")
def policy_bytes(tmp_path_factory) -> bytes:
    path = tmp_path_factory.mktemp("npz") / "p.npz"
    save_checkpoint(path, Network(TINY_ARCH, seed=0).astype(np.float32))
    return path.read_bytes()


def _rewrite_npz(blob: bytes, path: Path, key_choice: int, value) -> None:
    """The archive with one member replaced by `value` (or removed when value is None)."""
    with zipfile.ZipFile(io.BytesIO(blob)) as z:
        arrays = {n[:-4]: np.load(io.BytesIO(z.read(n)), allow_pickle=False)
                  for n in z.namelist()}
    key = sorted(arrays)[key_choice % len(arrays)]
    if value is None:
        del arrays[key]
    else:
        arrays[key] = value
    np.savez(path, **arrays)


NPZ_MEMBERS = {  # what a damaged archive may hold in place of one of its members
    "removed": None, "text": np.array("x"), "bad json": np.array('{"bad": json'),
    "scalar": np.array(7), "empty": np.array([]), "no rows": np.zeros((0, 3), np.float32),
    "nan": np.full((3, 3), np.nan, np.float32), "huge value": np.array([1e40]),
    "bool": np.array([True]), "bytes": np.arange(5, dtype=np.uint8),
    "huge array": np.zeros((2000, 2000), np.float32), "5-d": np.zeros((1,) * 5, np.int64),
}


@FUZZ
@given(how=st.sampled_from(["truncate", "flip", "member"]), where=st.integers(0, 10**7),
       bit=st.integers(0, 7), member=st.sampled_from(sorted(NPZ_MEMBERS)))
@pytest.mark.slow
def test_damaged_policy_npz_is_loaded_or_one_clear_error(tmp_path_factory, policy_bytes, how,
                                                         where, bit, member):
    path = tmp_path_factory.mktemp("npz") / "damaged.npz"
    if how == "truncate":
        path.write_bytes(policy_bytes[: where % len(policy_bytes)])
    elif how == "flip":
        buf = bytearray(policy_bytes)
        buf[where % len(buf)] ^= 1 << bit
        path.write_bytes(bytes(buf))
    else:
        _rewrite_npz(policy_bytes, path, where, NPZ_MEMBERS[member])
    try:
        load_checkpoint(path)
    except BerryError as exc:
        assert "\n" not in str(exc) and str(path) in str(exc), str(exc)
    code, err = run_cli(["policy", "show", str(path)])
    assert code in (0, 2) and "Traceback" not in err, err
