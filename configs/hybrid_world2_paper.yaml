# The paper's switch π^h for world 2 (docs/failure_modes.md): it reads what the paper's
# does, RGB-D, the goal and its previous decision; no clock, no proposals. Trained on
# world 2's custom split (which π^n never saw) with Redwood+ depth noise, π^n frozen
# (configs/neural_world2.yaml's weights), π^c fixed, 12 envs per batch as in the paper.
# A DAgger warm start on the oracle switch's labels (at every step, the proposal the true
# geodesic field prefers by more than 0.1 m, else the classical planner's; the previous
# decision hidden so that it cannot learn to repeat itself), then PPO at a low rate:
#   hybridnav train hybrid --config configs/hybrid_world2_paper.yaml \
#     --neural weights/neural_world2.pt [--resume]
# The camera and visual encoder are π^n's (LoCoBot camera, images averaged to 40x30).
seed: 0
total_steps: 92160
num_envs: 12
workers: 2
split: custom
world: 2
out_dir: runs/hybrid_world2_paper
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
  proposals: false
  clock: false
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
