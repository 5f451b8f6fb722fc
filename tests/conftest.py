"""Shared fixtures: a tiny policy and an easy world that learn in seconds."""

from pathlib import Path

import numpy as np
import pytest

from berry_edge.nn.checkpoint import save_checkpoint
from berry_edge.nn.network import Network

DATA = Path(__file__).resolve().parent / "data"
EASY_WORLD = str(DATA / "world_easy.yaml")

TINY_ARCH = {
    "name": "tiny", "input": "depth", "obs": {"depth": [1, 48, 48], "goal": [4]},
    "layers": [{"type": "conv2d", "out": 4, "kernel": 4, "stride": 4, "padding": 0},
               {"type": "relu"}, {"type": "maxpool2d", "kernel": 2}, {"type": "flatten"},
               {"type": "concat", "key": "goal"}, {"type": "linear", "out": 64},
               {"type": "relu"}, {"type": "linear", "out": 25}],
}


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
