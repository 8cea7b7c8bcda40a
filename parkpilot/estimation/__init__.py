"""parkpilot.estimation: the EKF that turns raw measurements into the EgoState the drivers act on."""
from parkpilot.estimation.config import EkfConfig
from parkpilot.estimation.ekf import Ekf
from parkpilot.estimation.model import LABELS

__all__ = ["Ekf", "EkfConfig", "LABELS"]
