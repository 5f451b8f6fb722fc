"""berry-edge: emulated on-device RL on an undervolted accelerator (BERRY, DAC 2023)."""

__version__ = "0.1.0"
