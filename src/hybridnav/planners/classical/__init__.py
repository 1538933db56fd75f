"""The classical planner π^c: an Egomap from depth and odometry, FMM planning on it."""

from hybridnav.planners.classical.egomap import (
    Egomap,
    EgomapConfig,
    backproject_depth,
    obstacle_band,
)
from hybridnav.planners.classical.fmm_planner import (
    CLASSICAL_SENSORS,
    ClassicalConfig,
    ClassicalPlanner,
)

__all__ = [
    "CLASSICAL_SENSORS",
    "ClassicalConfig",
    "ClassicalPlanner",
    "Egomap",
    "EgomapConfig",
    "backproject_depth",
    "obstacle_band",
]
