"""The policies the paper's tables need, found by name in policies/ (or given as files),
with the `berry-edge train` command that makes each one that is not shipped."""

from __future__ import annotations

from collections.abc import Mapping
from pathlib import Path

from berry_edge.errors import BerryError
from berry_edge.resources import resolve

_CLASSICAL = "--mode classical --steps 60000 --seed 1 --set eval_every=1250"
_BERRY = "--mode berry --ber 0.005 --steps 60000 --seed 1 --set eval_every=1250"
_PREVIOUS_CLASSICAL = "--mode classical --quantization-aware --steps 60000 --seed 1"
_PREVIOUS_BERRY = ("--mode berry --ber 0.005 --quantization-aware --per-sample-activation-errors "
                   "--selection error_free --warmup-updates 7500 --steps 70000 --seed 1 "
                   "--set eval_every=1250")
"""The recipe of the policies shipped before 2026-12-22 (in today's options; its rounding
has changed since, so the command trains other weights than the files)."""


def _train(name: str, recipe: str, extra: str = "", run: str | None = None,
           file: str = "best.npz") -> str:
    run = run or name
    return (f"berry-edge train {recipe}{extra} --out runs/{run} && "
            f"cp runs/{run}/{file} policies/{name}.npz")


TRAIN_COMMANDS: dict[str, str] = {
    "c3f2-classical": _train("c3f2-classical", _CLASSICAL),
    "c3f2-berry": _train("c3f2-berry", _BERRY),
    # the environments and uavs-models tables' policies are still the previous recipe's
    **{f"c3f2-{mode}-{world}": _train(f"c3f2-{mode}-{world}", recipe, f" --world {world}")
       for world in ("sparse", "dense")
       for mode, recipe in (("classical", _PREVIOUS_CLASSICAL), ("berry", _PREVIOUS_BERRY))},
    "c5f4-classical": _train("c5f4-classical", _PREVIOUS_CLASSICAL, " --policy c5f4"),
    "c5f4-berry": _train("c5f4-berry", _PREVIOUS_BERRY, " --policy c5f4"),
    # the ablation's variants: one choice of the recipe switched back each, and all at once
    "c3f2-classical-qat": _train("c3f2-classical-qat", _PREVIOUS_CLASSICAL),
    "c3f2-berry-per-sample": _train("c3f2-berry-per-sample", _BERRY,
                                    " --per-sample-activation-errors"),
    "c3f2-berry-warmup": _train("c3f2-berry-warmup", "--mode berry --ber 0.005 "
                                "--warmup-updates 7500 --steps 70000 --seed 1 "
                                "--set eval_every=1250"),
    "c3f2-berry-error-free-selection": _train("c3f2-berry-error-free-selection", _BERRY,
                                              run="c3f2-berry", file="best-error-free.npz"),
    "c3f2-berry-previous": _train("c3f2-berry-previous", _PREVIOUS_BERRY),
}
"""Every policy a table uses, by the name it is looked up under in policies/, and how it is
(or would be) trained (policies/README.md): the paper-faithful recipe for the C3F2 pair on
the medium world, the previous one for the other worlds and the C5F4, and the ablation's
variants."""


class Policies:
    """Name -> policy file: a file given for the name (`berry-edge reproduce --policy
    NAME=FILE`), else policies/NAME.npz of the installation."""

    def __init__(self, files: Mapping[str, str] | None = None, bundled: bool = True) -> None:
        """`bundled=False` looks only at `files` (a test's stand-in policies)."""
        self.files, self.bundled = dict(files or {}), bundled
        for name, path in self.files.items():
            if name not in TRAIN_COMMANDS:
                raise BerryError(f"--policy {name}=...: no table uses a policy named '{name}' "
                                 f"(known: {', '.join(TRAIN_COMMANDS)})")
            if not Path(path).is_file():
                raise BerryError(f"--policy {name}: file not found: {path}")

    def find(self, name: str) -> str | None:
        """What a Case loads for `name` (the bundled name itself, or the given file), or None
        when the policy is neither shipped nor given."""
        if name in self.files:
            return self.files[name]
        if not self.bundled:
            return None
        try:
            resolve("policies", name, ".npz", "policy")
        except BerryError:
            return None
        return name

    def missing(self, names: list[str]) -> list[str]:
        return [n for n in names if self.find(n) is None]


def parse_policy_files(items: list[str]) -> dict[str, str]:
    """NAME=FILE pairs of the command line."""
    files = {}
    for item in items:
        name, sep, path = item.partition("=")
        if not sep or not name or not path:
            raise BerryError(f"--policy takes NAME=FILE, got '{item}'")
        files[name] = path
    return files
