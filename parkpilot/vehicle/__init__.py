"""Vehicle port and the real-car (CAN) implementation."""
from parkpilot.vehicle.port import Vehicle

__all__ = ["Vehicle"]
