"""hybridnav: PointGoal navigation that learns whom to trust."""

__version__ = "0.1.0"


def _register_envs() -> None:
    """`gymnasium.make("hybridnav/PointNav-v0", split="val", world=2, camera="locobot", ...)`
    once hybridnav is imported (or `gymnasium.make("hybridnav:hybridnav/PointNav-v0")`), and
    `gymnasium.make_vec(..., num_envs=N)` through `hybridnav.sim.gym_vector`."""
    try:
        from gymnasium.envs.registration import register, registry
    except ImportError:  # pragma: no cover - gymnasium is a dependency
        return
    if "hybridnav/PointNav-v0" not in registry:
        register(id="hybridnav/PointNav-v0", entry_point="hybridnav.sim.env:make_env",
                 vector_entry_point="hybridnav.sim.gym_vector:make_vec",
                 max_episode_steps=500)  # fmt: skip


_register_envs()
