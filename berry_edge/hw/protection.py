"""Protection of the accelerator's SRAM against low-voltage faults, and what it costs.

Three mechanisms, each off by default (the paper's device has none):

- SECDED ECC on the weight SRAM and/or the activation SRAM (`berry_edge.hw.ecc`): one check
  byte per 8 data bytes in cells of the same die; every access touches 9/8 of the cells and
  runs the encoder (writes) or the decoder (reads);
- stuck-aware write-verify of the weights (`berry_edge.hw.writeverify`): every weight
  write-back is read back and settled on the nearest code the cells hold; its extra reads
  and writes are counted where it runs;
- a stuck-aware activation buffer (`activation_remap`): the activation buffer is small and
  its faults are persistent, so a march test at load time finds every stuck cell, and each
  activation is stored as the nearest int8 code those cells hold
  (`berry_edge.hw.writeverify.nearest_codes`); every activation write pays a lookup of its
  byte's stuck mask and values.

Beside them, the unsigned decoding of non-negative activations is a decoder setting of the
accelerator (an option of its `DeviceSpec`), free in this energy model.

`Protection.energy_overhead_j(cost)` is the extra energy of one forward pass at the nominal
supply, from the systolic counts; processing-energy savings with protection are
(V_nom / V)^2 x E / (E + overhead).
"""

from __future__ import annotations

from dataclasses import dataclass

from berry_edge.hw.ecc import UNCORRECTABLE, WORD_BYTES
from berry_edge.hw.energy import ECC_ENERGY_PJ, OP_ENERGY_PJ
from berry_edge.hw.systolic import NetworkCost

REMAP_LOOKUP_BYTES = 2
"""The activation remap reads, per activation byte it writes, that byte's stuck mask and
stuck values (one byte each) from a protected table the size of twice the buffer."""


@dataclass(frozen=True)
class Protection:
    """Which protection the accelerator's SRAM has."""

    weight_ecc: bool = False
    """SECDED ECC on the weight SRAM."""
    activation_ecc: bool = False
    """SECDED ECC on the activation SRAM."""
    uncorrectable: str = "raw"
    """What an ECC read returns for a detected uncorrectable word: "raw" data bits or "zero"."""
    write_verify: bool = False
    """Stuck-aware write-verify of every weight write (not with weight ECC)."""
    activation_remap: bool = False
    """Stuck-aware activation buffer (not with activation ECC): a march test at load time
    (write all 0s, read, write all 1s, read) finds every stuck cell of the buffer, and each
    activation is then stored as the nearest code its cells can hold."""

    def __post_init__(self) -> None:
        if self.uncorrectable not in UNCORRECTABLE:
            raise ValueError(f"uncorrectable must be one of {UNCORRECTABLE}, "
                             f"got {self.uncorrectable!r}")
        if self.write_verify and self.weight_ecc:
            raise ValueError("write-verify reads the raw cells: it does not combine with "
                             "weight ECC")
        if self.activation_remap and self.activation_ecc:
            raise ValueError("the activation remap stores raw codes: it does not combine "
                             "with activation ECC")

    @property
    def any(self) -> bool:
        return (self.weight_ecc or self.activation_ecc or self.write_verify
                or self.activation_remap)

    def energy_overhead_j(self, cost: NetworkCost) -> float:
        """Extra energy of one forward pass at the nominal supply: the check bytes read and
        written, the ECC encoder/decoder runs and the activation remap's lookups.
        Write-verify costs nothing per inference: its extra reads and writes happen at
        write-back and are counted in `Accelerator.write_verify_stats`."""
        read, write = OP_ENERGY_PJ["sram_read_byte"], OP_ENERGY_PJ["sram_write_byte"]
        pj = 0.0
        if self.weight_ecc:
            weight_bytes = cost.total("weight_reads")
            pj += weight_bytes / WORD_BYTES * (read + ECC_ENERGY_PJ["decode_word"])
        writes = sum(g.m * g.n for g in cost.layers)
        if self.activation_ecc:
            reads = cost.total("input_reads")
            pj += reads / WORD_BYTES * (read + ECC_ENERGY_PJ["decode_word"])
            pj += writes / WORD_BYTES * (write + ECC_ENERGY_PJ["encode_word"])
        if self.activation_remap:  # the stored stuck mask and values of each byte written
            pj += writes * REMAP_LOOKUP_BYTES * read
        return pj * 1e-12


NO_PROTECTION = Protection()


def protection_label(protection: Protection) -> str:
    """A short name: "none", or the parts joined by "+" ("ecc-weights+ecc-activations")."""
    parts = [name for name, on in (("ecc-weights", protection.weight_ecc),
                                   ("ecc-activations", protection.activation_ecc),
                                   ("write-verify", protection.write_verify),
                                   ("remap-activations", protection.activation_remap)) if on]
    if parts and protection.uncorrectable != "raw" and (protection.weight_ecc
                                                        or protection.activation_ecc):
        parts.append(f"uncorrectable-{protection.uncorrectable}")
    return "+".join(parts) or "none"
