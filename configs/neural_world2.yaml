# π^n for world 2 (docs/failure_modes.md): the speed-sized CPU preset (configs/neural_cpu.yaml:
# ResNet18 of base width 4 on the LoCoBot camera's images averaged to 40x30, a GRU of 256,
# 16 envs in 2 workers, one PPO epoch per update), fine-tuned with PPO from that preset's
# own π^n (weights/candidates/neural_cpu_fast.pt, 4.1M steps on world 1's train split) on
# world 2's train split with Redwood+ depth noise, the setting it is tested in. It never
# sees a custom or val scene. Resumable in pieces:
#   hybridnav train neural --config configs/neural_world2.yaml [--resume]
seed: 0
total_steps: 3000000
num_envs: 16
workers: 2
split: train
world: 2
init_weights: weights/candidates/neural_cpu_fast.pt
out_dir: runs/neural_world2
checkpoint_every: 20
snapshot_every: 100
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
  # depth_metres and odometry feed the classical teacher and the memory ring
  sensors: [rgb, depth, pointgoal_with_gps_compass, depth_metres, odometry]
  max_depth: 10.0
  depth_noise: redwood+    # the noise it is tested with (the paper trains π^n with it too)
  render_threads: 0
  episodes_per_goal: 4
  # a cheaper frame; a rare pixel differs from the default renderer's (docs)
  cull_back_faces: true
policy:
  rgb: true
  depth: true
  input_size: [30, 40]
  base_width: 4
  blocks: [2, 2, 2, 2]
  compressed_size: 768
  visual_size: 256
  hidden_size: 256
  num_layers: 2
  embed_size: 32
  head_hidden: 128
  depth_scan: 16
  odometry: true
  memory_ring: 16
  stop_within: 0.2
ppo:
  rollout_steps: 64
  epochs: 1
  num_minibatches: 2
  lr: 2.5e-4
  linear_lr_decay: true
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
imitation:
  steps: 0
  teacher: classical
  hide_prev_action: true
  replay_steps: 65536
  replay_batches: 8
  beta_start: 1.0
  beta_end: 0.0
  lr: 1.0e-3
  bc_coef: 1.0
  epochs: 2
