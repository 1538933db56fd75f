# Our best switch π^h for world 2: the paper's switch (configs/hybrid_world2_paper.yaml) plus
# what it may read beyond the paper: the two planners' proposals and the clock (steps taken /
# max_steps; not in the paper, reported as such). The same warm start on the oracle switch's
# labels, so that the clock is one input among others rather than the rule it imitates:
#   hybridnav train hybrid --config configs/hybrid_world2_best.yaml \
#     --neural weights/neural_world2.pt [--resume]
seed: 0
total_steps: 92160
num_envs: 12
workers: 2
split: custom
world: 2
out_dir: runs/hybrid_world2_best
checkpoint_every: 10
device: cpu
torch_threads: 1
update_threads: 1
neural_weights: weights/neural_world2.pt
env:
  camera: locobot
  sensors: [rgb, depth, pointgoal_with_gps_compass, depth_metres, odometry]
  max_depth: 10.0
  depth_noise: redwood+
  render_threads: 0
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
  proposals: true
  clock: true
ppo:
  rollout_steps: 64
  epochs: 2
  num_minibatches: 2
  lr: 2.5e-5
  gamma: 0.99
  gae_lambda: 0.95
  clip: 0.2
  value_coef: 0.5
  entropy_coef: 0.01
  max_grad_norm: 0.5
imitation:
  steps: 76800
  teacher: oracle
  switch_margin: 0.1
  hide_prev_action: true
  replay_steps: 12288
  replay_batches: 4
