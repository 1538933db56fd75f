"""The neural planner π^n: a ResNet + GRU actor-critic and its Planner wrapper."""

from hybridnav.planners.neural.planner import NeuralPlanner
from hybridnav.planners.neural.policy import ActorCritic, PolicyConfig, prepare_observations
from hybridnav.planners.neural.weights import WeightsError, load_weights, save_weights

# odometry: read only by weights trained with `policy.odometry`
NEURAL_SENSORS = ("rgb", "depth", "pointgoal_with_gps_compass", "odometry")

__all__ = [
    "NEURAL_SENSORS",
    "ActorCritic",
    "NeuralPlanner",
    "PolicyConfig",
    "WeightsError",
    "load_weights",
    "prepare_observations",
    "save_weights",
]
