# The high-level switch π^h, sized for 2 CPU cores: the architecture of the CPU neural
# planner (its visual encoder starts from π^n's), trained on the custom split (which π^n
# never saw), π^n frozen, π^c fixed, 12 envs per batch as in the paper, with Redwood+ depth
# noise (the paper also trains with it). 60 updates (46,080 steps, with the sim-eval
# camera):
#   hybridnav train hybrid --config configs/hybrid_cpu.yaml --neural weights/neural_cpu.pt
# It reads the clock (`policy.clock`, not in the paper: steps taken / max_steps) and the two
# proposals (`policy.proposals`, not in the paper). The first 38,400 steps are a DAgger warm
# start on the fallback rule (imitation.teacher: fallback — the classical planner for the
# first 250 steps of an episode, π^n after them), with each episode's clock starting at a
# random step up to 400 (imitation.clock_start_max: on the custom split the classical
# planner finishes almost every episode long before step 250, so the rule's second half
# would go unseen) and no previous decision shown (imitation.hide_prev_action: with it the
# switch learns to repeat its last decision, the copycat shortcut); the last 12,288
# labelled steps replayed. PPO, at a tenth of the paper's learning rate, the last 7,680
# steps (at the paper's rate its 10 updates undid the warm start; docs/experiments.md,
# "Table II with the shipped weights").
# The camera is the shipped π^n's (sim-eval, 64x64 input).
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
  steps: 38400
  teacher: fallback
  fallback_after: 250
  clock_start_max: 400
  hide_prev_action: true
  replay_steps: 12288
  replay_batches: 4
