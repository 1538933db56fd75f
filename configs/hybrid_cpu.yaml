# The high-level switch π^h, sized for 2 CPU cores: the architecture of the CPU neural
# planner (its visual encoder starts from π^n's), trained with PPO on the custom split
# (which π^n never saw), π^n frozen, π^c fixed, 12 envs per batch as in the paper. The CPU
# budget is 100 updates (76,800 steps, ~15 min on 2 cores), so the learning rate is 4x the
# paper's: a 2-action policy under PPO's clip tolerates it.
#   hybridnav train hybrid --config configs/hybrid_cpu.yaml --neural weights/neural_cpu.pt
# `--set imitation.steps=N` warm-starts the switch by DAgger from the oracle switch first
# (README, "Measured": with the shipped π^n it then trusts π^n more and scores less).
seed: 0
total_steps: 76800
num_envs: 12
workers: 2
split: custom
out_dir: runs/hybrid_cpu
checkpoint_every: 10
device: cpu
torch_threads: 1
update_threads: 1
neural_weights: weights/neural_cpu.pt
env:
  camera: locobot
  sensors: [rgb, depth, pointgoal_with_gps_compass, depth_metres, odometry]
  max_depth: 10.0
  depth_noise: none
  render_threads: 0
policy:
  rgb: true
  depth: true
  input_size: [60, 80]
  base_width: 8
  blocks: [2, 2, 2, 2]
  compressed_size: 768
  visual_size: 256
  hidden_size: 256
  num_layers: 2
  embed_size: 32
  head_hidden: 128
ppo:
  rollout_steps: 64
  epochs: 2
  num_minibatches: 2
  lr: 1.0e-3
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
