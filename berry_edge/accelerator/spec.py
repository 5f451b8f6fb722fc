"""What an accelerator is built from: one frozen `DeviceSpec`, made once at the boundary.

A device is a die of a chip at a supply (no chip: the fault-free SRAM of offline training
and of the random-bit-error maps), which of its buffers fault, how the decoder reads
activations, how its SRAM is protected and whether learning steers the master weights
toward what the cells hold. The CLI builds the spec from its flags, the run configs
(`rl.config`) and the evaluation cases (`experiments.evaluate.Case`) carry it, and
`Accelerator.from_spec` is the one place that turns it into a device.

Each field's metadata is its command-line option: the flag and its help. The CLI adds the
options of the fields a command takes and builds the spec back from the parsed arguments
(`berry_edge.cli.device`), so a device option has one name, type, default and help. The
run configs record the fields they take flat in their config.json, under these names.
"""

from __future__ import annotations

import dataclasses
from dataclasses import dataclass, field
from typing import Any

from berry_edge.errors import BerryError
from berry_edge.hw.chip import Chip
from berry_edge.hw.ecc import UNCORRECTABLE
from berry_edge.hw.protection import Protection
from berry_edge.hw.writeverify import check_steering

ECC_TARGETS = ("weights", "activations", "all")
"""The SRAMs `DeviceSpec.ecc` can put SECDED ECC on."""


def option(default: Any, flag: str, help: str, **argparse: Any) -> Any:
    """A `DeviceSpec` field with its command-line option: `flag`, its `help` and further
    argparse keywords (`metavar`, `choices`). A bool field's flag sets the opposite of
    the field's default."""
    return field(default=default, metadata={"flag": flag, "help": help, **argparse})


@dataclass(frozen=True)
class DeviceSpec:
    """One device: die `die` of `chip` at `vdd_rel` with its decoding and protection (see
    each field's help). Invalid combinations are refused when the spec is made, in one
    line naming the option; whether the chip's profile allows the vdd is checked where the
    chip is loaded (`Chip.check_vdd`)."""

    chip: str | None = option(None, "--chip", "chip name or profile YAML")
    vdd_rel: float | None = option(
        None, "--vdd", "supply in multiples of Vmin (0.70), in volts with a V suffix (0.49V), "
                       "or 'nominal' = 1.00 V", metavar="VDD")
    die: int = option(0, "--die", "the die (fault map) the device carries")
    activation_faults: bool = option(
        True, "--weights-only", "fault the weights only (default: weights and activations, "
                                "as the paper)")
    unsigned_activations: bool = option(
        False, "--unsigned-activations",
        "decode activations that are >= 0 by design (ReLU outputs, the depth image) as 7-bit "
        "magnitudes, ignoring bit 7 (default: signed int8, as in the paper)")
    ecc: str | None = option(
        None, "--ecc", "SECDED (72, 64) ECC on the weight SRAM, the activation SRAM or all of "
                       "them (check bits in cells of the same die; default: none, as in the "
                       "paper)", choices=ECC_TARGETS)
    uncorrectable: str = option(
        "raw", "--uncorrectable", "what an ECC read returns for a detected uncorrectable "
                                  "word: the raw data bits or zeros", choices=UNCORRECTABLE)
    write_verify: bool = option(
        False, "--write-verify", "stuck-aware write-verify of the weights: read back every "
                                 "write and store the nearest code the faulty cells hold")
    remap_activations: bool = option(
        False, "--remap-activations",
        "stuck-aware activation buffer: a march test at load finds its stuck cells; each "
        "activation is stored as the nearest code they hold (not with activation ECC)")
    steer_masters: float = option(
        0.0, "--steer-masters", "with --write-verify, while learning: at every write-back, "
                                "move the master weights the cells cannot store this "
                                "fraction of the way to what the cells hold (1: onto it; "
                                "0: off)", metavar="RATE")

    def __post_init__(self) -> None:
        if self.die < 0:
            raise BerryError(f"--die must be >= 0, got {self.die}")
        if self.ecc is not None and self.ecc not in ECC_TARGETS:
            raise BerryError(f"ecc must be one of {', '.join(ECC_TARGETS)}, got {self.ecc!r}")
        try:
            self.protection  # noqa: B018 (built to be checked)
        except ValueError as exc:
            raise BerryError(str(exc)) from None
        check_steering(self.steer_masters, self.write_verify)

    @property
    def protection(self) -> Protection:
        """The SRAM protection the spec asks for (`berry_edge.hw.protection`)."""
        return Protection(weight_ecc=self.ecc in ("weights", "all"),
                          activation_ecc=self.ecc in ("activations", "all"),
                          uncorrectable=self.uncorrectable, write_verify=self.write_verify,
                          activation_remap=self.remap_activations)

    def load_chip(self) -> Chip | None:
        """The chip's profile (None: the fault-free device)."""
        return Chip.load(self.chip) if self.chip is not None else None

    def at_vdd(self, text: str | float) -> DeviceSpec:
        """This device at the supply `text` names for its chip (multiples of V_min, volts
        with a V suffix or 'nominal': `Chip.parse_vdd`, which also holds it to the chip's
        range)."""
        return dataclasses.replace(self, vdd_rel=Chip.load(self.chip).parse_vdd(text))

    def on_die(self, die: int) -> DeviceSpec:
        """The same device on another die."""
        return dataclasses.replace(self, die=die)

    def unprotected(self) -> DeviceSpec:
        """The same device without SRAM protection and without steering."""
        return dataclasses.replace(self, ecc=None, uncorrectable="raw", write_verify=False,
                                   remap_activations=False, steer_masters=0.0)

    def changed(self) -> dict[str, Any]:
        """The fields that differ from `DeviceSpec()`'s, by name, in field order."""
        return {f.name: getattr(self, f.name) for f in dataclasses.fields(self)
                if getattr(self, f.name) != f.default}


FAULT_FREE = DeviceSpec()
"""The device without a chip: fault-free SRAM (offline training, random bit-error maps)."""
DEVICE_FIELDS = {f.name: f for f in dataclasses.fields(DeviceSpec)}
"""Every field of a `DeviceSpec` by name, with its option in its metadata."""
