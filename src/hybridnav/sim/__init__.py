"""How the world is sensed and moved in: the renderer (and, later, agent, noise, envs)."""
