"""2D plane-strain FE model of the foot (sagittal 2nd-ray section): pure core, no transport."""

from .errors import FootError, InvalidPose, InvalidState, NotConverged, PoseOutsideEnvelope
from .model import (
    CHOKHANDRE_2012,
    ERDEMIR_2006,
    MTP_ELEMENTS,
    STANDING_FORCE,
    FootModel,
    FootShape,
    FootSolution,
    FootState,
    Standing,
)

__all__ = [
    "CHOKHANDRE_2012",
    "ERDEMIR_2006",
    "MTP_ELEMENTS",
    "STANDING_FORCE",
    "FootError",
    "FootModel",
    "FootShape",
    "FootSolution",
    "FootState",
    "InvalidPose",
    "InvalidState",
    "NotConverged",
    "PoseOutsideEnvelope",
    "Standing",
]
