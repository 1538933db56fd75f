# The paper's neural planner: ResNet18 (GroupNorm) on RGB-D from the 256x256 sim-eval camera
# (halved to 128x128 as habitat-baselines does), 2-layer GRU of 512, embeddings of 32,
# habitat-baselines' PointNav PPO. Meant for GPUs with DD-PPO:
#   torchrun --nproc_per_node 8 -m hybridnav train neural --config configs/neural_paper.yaml
seed: 0
total_steps: 75000000
num_envs: 4            # per process (GPU)
workers: 4
split: train
out_dir: runs/neural_paper
checkpoint_every: 50
device: auto
env:
  camera: sim-eval
  sensors: [rgb, depth, pointgoal_with_gps_compass]
  max_depth: 10.0
  depth_noise: none
policy:
  rgb: true
  depth: true
  input_size: [128, 128]
  base_width: 32
  blocks: [2, 2, 2, 2]
  compressed_size: 2048
  visual_size: 512
  hidden_size: 512
  num_layers: 2
  embed_size: 32
ppo:
  rollout_steps: 128
  epochs: 4
  num_minibatches: 2
  lr: 2.5e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
  linear_lr_decay: true
