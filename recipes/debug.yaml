# Tiny adapter run: a few steps in seconds on a CPU (the end-to-end smoke test trains it).
#
# Launch:  frtc-train recipes/debug.yaml data.cache=CACHE output_dir=outputs/debug
# Assumes: CACHE is a latent cache written by `frtc-data cache-latents` (any encoder; `--encoder
#          pixels` on the simulated dataset is the quickest) with >= 2 episodes longer than
#          data.d_max frames; the last episode is held out for evaluation. No frozen policy:
#          L_policy is off. The tests build a tiny synthetic cache in a temp folder instead.
# Action space: absolute targets (roll-forward `absolute`); data.action_space auto checks a known
#          robot_type and refuses a relative-action cache (push-slide, push-relative): add
#          `adapter.rollforward.mode=delta adapter.rollforward.gain=auto` for those.
kind: adapter
output_dir: outputs/debug
seed: 0
resume: auto
device: cpu
precision: fp32
train:
  steps: 4
  batch_size: 8
  grad_clip: 1.0
  log_every: 1
  checkpoint_every: 2
  keep_checkpoints: 2
  eval_every: 2
  num_workers: 0
  progress: false
optim:
  name: adam
  lr: 1.0e-3
  final_lr: 1.0e-5
  warmup_steps: 1
  schedule: cosine
data:
  cache: outputs/debug_cache
  d_max: 4
  chunk_size: 4
  cameras: null
  eval_episodes: 1
adapter:
  rollforward: {mode: absolute}
  hidden: 16
  motion_dim: 16
  motion_layers: 1
  motion_heads: 2
  synth_dim: 8
  fuse_blocks: 1
  scm_hidden: 16
  scm_layers: 2
loss:
  state: 1.0
  obs: 1.0
  policy: 0.0
policy:
  backend: null
eval:
  batches: 2
  batch_size: 16
