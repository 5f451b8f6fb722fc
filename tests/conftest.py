"""Shared fixtures: a tiny policy and an easy world that learn in seconds; the loader of the
repository's scripts (examples/, tools/), which are not modules of the package."""

import importlib.util
import sys
from pathlib import Path
from types import ModuleType

import numpy as np
import pytest

from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import Network

DATA = Path(__file__).resolve().parent / "data"
REPOSITORY = Path(__file__).resolve().parent.parent
EASY_WORLD = str(DATA / "world_easy.yaml")

TINY_ARCH = {
    "name": "tiny", "input": "depth", "obs": {"depth": [1, 48, 48], "goal": [4]},
    "layers": [{"type": "conv2d", "out": 4, "kernel": 4, "stride": 4, "padding": 0},
               {"type": "relu"}, {"type": "maxpool2d", "kernel": 2}, {"type": "flatten"},
               {"type": "concat", "key": "goal"}, {"type": "linear", "out": 64},
               {"type": "relu"}, {"type": "linear", "out": 25}],
}


def load_script(relative: str) -> ModuleType:
    """The repository's script at `relative` (e.g. "tools/calibrate_flight.py"), imported as
    a module named after its folder and file (registered in sys.modules, as an import does:
    dataclasses look their module up there)."""
    path = REPOSITORY / relative
    name = f"{path.parent.name}_{path.stem}"
    if name not in sys.modules:
        spec = importlib.util.spec_from_file_location(name, path)
        sys.modules[name] = importlib.util.module_from_spec(spec)
        spec.loader.exec_module(sys.modules[name])
    return sys.modules[name]


def assert_names_the_field(load, path: Path, field: str | None) -> None:
    """`load(path)` raises one BerryError naming the file and the bad field (None: the YAML
    itself is malformed)."""
    from berry_edge.errors import BerryError

    with pytest.raises(BerryError) as info:
        load(path)
    message = str(info.value)
    assert str(path) in message
    assert (f"field '{field}'" in message) if field else "malformed YAML" in message


@pytest.fixture(scope="session")
def tiny_policy(tmp_path_factory) -> str:
    """An untrained tiny policy checkpoint (11 k parameters)."""
    path = tmp_path_factory.mktemp("policies") / "tiny.npz"
    save_checkpoint(path, Network(TINY_ARCH, seed=0).astype(np.float32))
    return str(path)
