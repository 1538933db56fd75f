# The neural planner sized to train fast on 2 CPU cores: the same ResNet18 + GRU code, base
# width 4 on the 160x120 LoCoBot camera's images area-averaged to 40x30, a GRU of 256, 16 envs
# in 2 worker processes, one PPO epoch per update, and a 240k-step DAgger warm start from the
# classical planner before PPO. Beside the paper's inputs π^n reads, as the shipped π^n does,
# the nearest depth of 16 image strips, its last measured motion, and a ring of the nearest
# obstacles of its own depth-and-odometry map (docs/neural_planner.md); STOP is masked until
# the goal sensor reads it within the success radius; the renderer skips back faces.
# `python benchmarks/train.py` times this file (issue 5: >= 500 env steps/s on 2 cores).
# Its candidate (weights/candidates/neural_cpu_fast.json has the exact commands; the first
# four ran with configs/neural_cpu_v1.yaml and these values as --set overrides, without
# culling) trained these 2.0M steps, a 300k-step fine-tune from its weights, a second one
# with this file as it is, and a third of 1.5M steps; what each reached on val is in
# docs/reproduce.md ("The speed-sized preset"). The fine-tunes with this file:
#   hybridnav train neural --config configs/neural_cpu.yaml --out runs/neural_cpu_ft \
#     --set init_weights=runs/neural_cpu/weights.pt --set total_steps=300000 \
#     --set imitation.steps=0 --set ppo.lr=1.0e-4 --set ppo.linear_lr_decay=true
#   hybridnav train neural --config configs/neural_cpu.yaml --out runs/neural_cpu_ft3 \
#     --set init_weights=runs/neural_cpu_ft/weights.pt --set total_steps=1500000 \
#     --set imitation.steps=0 --set ppo.lr=2.5e-4 --set ppo.linear_lr_decay=true --set seed=4
# The shipped weights/neural_cpu.pt is configs/neural_cpu_v1.yaml with the overrides in its
# manifest (sim-eval camera at 64x64, base width 8).
# `hybridnav train neural --config configs/neural_cpu.yaml`
seed: 0
total_steps: 2000000
num_envs: 16
workers: 2
split: train
out_dir: runs/neural_cpu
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
  depth_noise: none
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
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
imitation:
  steps: 240000
  teacher: classical
  hide_prev_action: true
  replay_steps: 65536
  replay_batches: 8
  beta_start: 1.0
  beta_end: 0.0
  lr: 1.0e-3
  bc_coef: 1.0
  epochs: 2
