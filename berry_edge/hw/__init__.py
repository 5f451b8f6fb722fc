"""The emulated accelerator: chip profiles, fault maps, bit-level SRAM, quantization, energy."""
