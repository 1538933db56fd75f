# configs/neural_cpu.yaml as it was before the speed-sized preset took that name (the same
# keys and values), kept under this name for the commands of the shipped π^n
# (weights/neural_cpu.json) and of the candidates in weights/candidates/, which ran with it
# as configs/neural_cpu.yaml.
# The neural planner sized to learn on 2 CPU cores in a few hours: the same ResNet18 + GRU
# code, base width 8, images area-averaged from the 160x120 LoCoBot camera to 80x60, a GRU
# of 256, and a DAgger warm start before PPO (the shipped checkpoint is trained with PPO
# after it). The teacher is the classical planner, which sees what the learner sees: a run
# imitating the privileged oracle learned to ignore the goal and dither (see issue 5).
# This file as it is (640k steps: 600k DAgger + 40k PPO) is the recipe of the first
# shipped planner, a copycat that repeats its last action (it fails almost every episode
# alone), and what `python benchmarks/train.py` times. The shipped weights/neural_cpu.pt is
# this file with
# the overrides in weights/neural_cpu.json ("trained_by"): the sim-eval camera at 64x64,
# hidden a_{t-1} while imitating, DAgger replay, depth scan, odometry, memory ring and the
# STOP mask: 240k DAgger and 1.66M PPO steps over eight command lines (its scores on val:
# docs/training.md, "Shipped weights"; docs/reproduce.md).
# `hybridnav train neural --config configs/neural_cpu.yaml`
seed: 0
total_steps: 640000
num_envs: 8
workers: 2
split: train
out_dir: runs/neural_cpu
checkpoint_every: 10
device: cpu
torch_threads: 1          # while env workers step, more threads fight them for the cores
# While PPO updates the env workers are idle, so 2 threads there shorten the update on an
# idle 2-core machine; where other jobs share the cores set 1 (`--set update_threads=1`):
# OpenMP's spinning threads then stall the update (docs/benchmarks.md, "Training threads").
# The thread count changes the float sums, so a run and its resumes must use one value to
# end with the same weights.
update_threads: 2
env:
  camera: locobot
  # depth_metres and odometry feed the classical teacher (the policy reads rgb and depth)
  sensors: [rgb, depth, pointgoal_with_gps_compass, depth_metres, odometry]
  max_depth: 10.0
  depth_noise: none
  render_threads: 0
  episodes_per_goal: 4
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
  lr: 2.5e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
imitation:
  steps: 600000
  teacher: classical
  beta_start: 1.0
  beta_end: 0.0
  lr: 1.0e-3
  bc_coef: 1.0
  epochs: 2
