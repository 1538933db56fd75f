"""How the planners learn: recurrent PPO with GAE, DD-PPO across processes, imitation warm start."""
