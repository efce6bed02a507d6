# The demo flow-matching policy for the simulated push scene (kind policy; CPU, ~15 minutes).
#
# Launch:  frtc-train recipes/demo_policy.yaml
# Assumes: the simulated dataset exists (frtc-data record-sim, then frtc-data convert
#          --preset frtc-sim, see recipes/demo_adapter.yaml); the exported policy folder is
#          outputs/demo_policy/model (what demo_adapter.yaml and cache-latents --encoder demo use).
# The sections of kind `policy` (dataset, model, loss) are defined by the demo-policy task
# (frtc_train/policy_training.py, docs/demo_policy.md); this file is the trainer's placeholder.
kind: policy
output_dir: outputs/demo_policy
seed: 0
resume: auto
device: auto
precision: fp32
train:
  steps: 3000
  batch_size: 64
  grad_clip: 1.0
  log_every: 25
  checkpoint_every: 500
  keep_checkpoints: 2
  eval_every: 0
  num_workers: 0
optim:
  name: adam
  lr: 3.0e-4
  final_lr: 1.0e-6
  warmup_steps: 100
  schedule: cosine
