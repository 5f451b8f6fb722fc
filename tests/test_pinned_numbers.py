"""The shipped policies' evaluation rows, pinned bit for bit.

`tests/data/pinned_evaluations.csv` holds the first two maps x two missions of four
`berry-edge evaluate` cases (`CASES`), written by `tests/data/pinned_regenerate.py`; last on
2026-12-22, for the re-trained `c3f2-classical` / `c3f2-berry`, p read as the bit error rate
and the flight chain per network (each meant to change them).

A refactoring of the accelerator, the fault injection or the mission loop that changes any
of these rows changes the published numbers; regenerate the file only for a change that is
meant to change them, and say so in the commit.
"""

from __future__ import annotations

import csv
from pathlib import Path

import pytest

from berry_edge.accelerator import DeviceSpec
from berry_edge.experiments.evaluate import Case, evaluate

PINNED = Path(__file__).parent / "data" / "pinned_evaluations.csv"
CASES = {
    "ber1": Case(policy="c3f2-berry", ber=0.01, episodes=2),
    "ber1w": Case(policy="c3f2-classical", device=DeviceSpec(activation_faults=False), ber=0.01,
                  episodes=2),
    "chip2": Case(policy="c3f2-classical", device=DeviceSpec("chip2", 0.70), episodes=2),
    "chip1u": Case(policy="c3f2-berry",
                   device=DeviceSpec("chip1", 0.70, unsigned_activations=True), episodes=2),
}


def _pinned() -> dict[str, list[dict[str, str]]]:
    out: dict[str, list[dict[str, str]]] = {}
    with PINNED.open(newline="") as fh:
        for row in csv.DictReader(fh):
            out.setdefault(row.pop("case"), []).append(row)
    return out


@pytest.mark.parametrize("name", sorted(CASES))
def test_shipped_policy_rows_are_unchanged_bit_for_bit(name):
    expected = _pinned()[name]
    rows, _ = evaluate(CASES[name], maps=2, workers=1)
    # the CLI writes each value with str() (csv), which round-trips a float exactly
    assert [{k: str(v) for k, v in r.items()} for r in rows] == expected
