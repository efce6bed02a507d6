# The demo flow-matching policy for the simulated push scenes (kind policy; 2 CPU cores, 12-15 min
# with torchrun: 10k steps at 13-14.5 steps/s; push: 96.7 % synchronous success over 3 x 50 episodes).
#
# Launch:  frtc-train recipes/demo_policy.yaml
#          or, on a busy 2-core machine (one thread per process avoids OpenMP spin-waiting):
#          OMP_NUM_THREADS=1 torchrun --nproc-per-node 2 -m frtc_train.cli.main recipes/demo_policy.yaml
#          then: frtc-train evaluate-policy outputs/demo_policy/model --episodes 50 --workers 2
# Assumes: the simulated dataset at outputs/sim_data, recorded and converted with
#            frtc-data record-sim --episodes 400 --output outputs/sim_rec --size 64 64 --workers 2
#            frtc-data convert outputs/sim_rec/episode_* --preset frtc-sim --output outputs/sim_data
#          (400 episodes, ~34k frames at 64x64, decoded into ~0.85 GB of memory). The auxiliary
#          targets (goal and puck positions) come from the dataset's sim.initial_state and a
#          replay of its actions; set data.aux=[] for a dataset that is not a sim recording.
#          The exported policy folder is outputs/demo_policy/model (what demo_adapter.yaml and
#          `cache-latents --encoder demo` use). See docs/demo_policy.md.
#          For the push-relative scene (--preset frtc-sim-relative) add `model.relative=false`
#          (its actions already are relative to the joints); `make demo` keeps the 10k steps.
kind: policy
output_dir: outputs/demo_policy
seed: 0
resume: auto
device: auto
precision: fp32
train:
  steps: 10000
  batch_size: 64
  grad_clip: 1.0
  log_every: 25
  checkpoint_every: 2500
  keep_checkpoints: 2
  eval_every: 2500
  num_workers: 0
optim:
  name: adam
  lr: 1.0e-3
  final_lr: 1.0e-5
  warmup_steps: 100
  schedule: cosine
data:
  dataset: outputs/sim_data
  cameras: [scene, wrist]
  aux: [goal, puck]
  eval_episodes: 10
  max_episodes: null
  shift: 0
model:
  chunk_size: 16
  relative: true
  image_size: [64, 64]
  grid: [8, 8]
  dim: 64
  widths: [16, 32, 64]
  keypoints: 32
  pooled: 32
  context: 256
  hidden: 512
  depth: 3
  num_steps: 10
loss:
  aux: 1.0
eval:
  batches: 4
  batch_size: 64
  seed: 1234
