# The high-level switch π^h, sized for 2 CPU cores: the architecture of the CPU neural
# planner (its visual encoder starts from π^n's), trained on the custom split (which π^n
# never saw), π^n frozen, π^c fixed, 12 envs per batch as in the paper, with Redwood+ depth
# noise (the paper also trains with it). 60 updates (46,080 steps, ~36 min on 2 cores with
# the sim-eval camera):
#   hybridnav train hybrid --config configs/hybrid_cpu.yaml --neural weights/neural_cpu.pt
# The first 38,400 steps are a DAgger warm start from the sticky oracle switch held back by
# 0.05 m (imitation.switch_margin / switch_sticky: the other planner is the label only
# where it is better by more than 0.05 m on the true geodesic field, else the previous
# decision; the last 12,288 labelled steps replayed); PPO, at the paper's learning rate,
# the last 7,680. It reads the two proposals (`policy.proposals`, not in the paper), so that
# it can refuse π^n's STOP where it otherwise trusts π^n (README, "Measured"). The camera is
# the shipped π^n's (sim-eval, 64x64 input).
seed: 0
total_steps: 46080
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
  camera: sim-eval
  sensors: [rgb, depth, pointgoal_with_gps_compass, depth_metres, odometry]
  max_depth: 10.0
  depth_noise: redwood+
  render_threads: 0
policy:
  rgb: true
  depth: true
  input_size: [64, 64]
  base_width: 8
  blocks: [2, 2, 2, 2]
  compressed_size: 768
  visual_size: 256
  hidden_size: 256
  num_layers: 2
  embed_size: 32
  head_hidden: 128
  proposals: true
ppo:
  rollout_steps: 64
  epochs: 2
  num_minibatches: 2
  lr: 2.5e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
imitation:
  steps: 38400
  replay_steps: 12288
  replay_batches: 4
  switch_margin: 0.05
  switch_sticky: true
