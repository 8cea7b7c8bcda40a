"""parkpilot: learn to park a car end to end."""

from parkpilot.cpu_kernels import pin_cpu_kernels

pin_cpu_kernels()      # before anything imports numpy: bit-exact replays across CPUs (cpu_kernels.py)

__version__ = "0.1.0"
