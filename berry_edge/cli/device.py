"""The device options of the commands, made from `DeviceSpec`'s fields.

Each field of `berry_edge.accelerator.spec.DeviceSpec` carries its option (flag and help) in
its metadata; a command names the fields it takes, `add_device_arguments` adds their
options and `device_from_args` builds the spec back from the parsed arguments. The
arguments' names are the fields' names (`args.vdd_rel` holds the --vdd text).
"""

from __future__ import annotations

import argparse
import dataclasses
from collections.abc import Collection, Sequence

from berry_edge.accelerator.spec import DEVICE_FIELDS, FAULT_FREE, DeviceSpec


def add_device_arguments(parser: argparse.ArgumentParser, names: Sequence[str],
                         defaults: DeviceSpec = FAULT_FREE,
                         required: Collection[str] = ()) -> None:
    """One option per field in `names`, typed by the field and defaulting to `defaults`'
    value (said in its help unless None). A bool field's flag sets the opposite of the
    field's own default (--weights-only turns `activation_faults` off); --vdd is text,
    resolved against the chip by `device_from_args`."""
    for name in names:
        f = DEVICE_FIELDS[name]
        options = dict(f.metadata)
        flag, text = options.pop("flag"), options.pop("help")
        default = getattr(defaults, name)
        if f.type == "bool":
            parser.add_argument(flag, dest=name, action="store_const", const=not f.default,
                                default=default, help=text)
            continue
        if default is not None and name not in required:
            text += f" (default {default})"
        parser.add_argument(flag, dest=name, type={"int": int, "float": float}.get(f.type, str),
                            default=default, required=name in required, help=text, **options)


def device_from_args(args: argparse.Namespace, names: Sequence[str],
                     base: DeviceSpec = FAULT_FREE) -> DeviceSpec:
    """`base` with the options of `names` as parsed; a --vdd given is resolved against the
    chip (`DeviceSpec.at_vdd`: one line if the chip or the vdd is bad)."""
    spec = dataclasses.replace(base, **{n: getattr(args, n) for n in names if n != "vdd_rel"})
    vdd = getattr(args, "vdd_rel", None) if "vdd_rel" in names else None
    return spec.at_vdd(vdd) if vdd is not None else spec


def device_argv(spec: DeviceSpec, names: Sequence[str], defaults: DeviceSpec = FAULT_FREE
                ) -> list[str]:
    """The options of `names` that give `spec` from `defaults`, as command-line words (what
    a report prints to run the command again)."""
    words = []
    for name in names:
        value, f = getattr(spec, name), DEVICE_FIELDS[name]
        if value != getattr(defaults, name):
            words += [f.metadata["flag"]] if f.type == "bool" else [f.metadata["flag"], str(value)]
    return words
