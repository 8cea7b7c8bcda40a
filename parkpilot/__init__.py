"""parkpilot: learn to park a car end to end."""

__version__ = "0.1.0"
