"""hybridnav: PointGoal navigation that learns whom to trust."""

__version__ = "0.1.0"
