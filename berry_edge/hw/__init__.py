"""The emulated accelerator: chip profiles, fault maps, bit-level SRAM, quantization, energy.

The public API users write their own tests against::

    from berry_edge.hw import Chip, SRAM
    chip = Chip.load("chip2")                      # bundled name or path to a profile
    chip.ber(0.70)                                 # bit error rate at 0.70 Vmin
    sram = SRAM(4096, chip=chip, vdd=0.70, die=0)  # chip=None: fault-free
    sram.write(0, data); sram.read(0, 4096); sram.faulty_mask(0, 4096)
    sram.vdd = 0.65                                # lowering adds faults; raising restores nothing
"""

from berry_edge.hw.biterrors import (
    FreshBitErrors,
    PersistentBitErrors,
    Site,
    flip_random_bits,
    random_bit_positions,
)
from berry_edge.hw.chip import Chip, parse_vdd
from berry_edge.hw.faultmap import fault_map
from berry_edge.hw.quant import QTensor, dequantize, quantize
from berry_edge.hw.sram import SRAM

__all__ = [
    "SRAM",
    "Chip",
    "FreshBitErrors",
    "PersistentBitErrors",
    "QTensor",
    "Site",
    "dequantize",
    "fault_map",
    "flip_random_bits",
    "parse_vdd",
    "quantize",
    "random_bit_positions",
]
