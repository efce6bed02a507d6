# FutureRTC adapter for a frozen LeRobot SmolVLA with the paper's hyperparameters (GPU).
#
# Launch:  frtc-train recipes/smolvla_adapter.yaml data.cache=CACHE policy.checkpoint=CKPT
#          torchrun --nproc-per-node 4 -m frtc_train.cli.main recipes/smolvla_adapter.yaml ...
#          (train.batch_size is the global batch: 128 = 4 ranks x 32)
# Assumes: CKPT is a local SmolVLA `pretrained_model` folder (no hub access; pass
#          policy.options.vlm=DIR when its vlm_model_name is a hub id), CACHE was written by
#          `frtc-data cache-latents DATASET --encoder smolvla --checkpoint CKPT --dtype bfloat16`
#          (64 x 960 latents per camera), and the dataset is a 14-D bimanual joint rig whose
#          actions are absolute leader-arm targets (ALOHA preset). For end-effector deltas
#          (e.g. LIBERO) use recipes/smolvla_libero_adapter.yaml (docs/vla_backends.md).
# Action space: absolute joint targets (roll-forward `absolute`); the follower lags its leader,
#          which the paper's SCM cannot see, so `scm_context` is on (docs/adapter.md).
#          Paper: Adam, lr 3e-4 cosine to 1e-6, batch 128, 200k steps, lambda 10, d ~ U[1, 20].
kind: adapter
output_dir: outputs/smolvla_adapter
seed: 0
resume: auto
device: auto
precision: auto
train:
  steps: 200000
  batch_size: 128
  grad_clip: 1.0
  log_every: 50
  checkpoint_every: 5000
  keep_checkpoints: 3
  eval_every: 5000
  num_workers: 4
optim:
  name: adam
  lr: 3.0e-4
  final_lr: 1.0e-6
  warmup_steps: 1000
  schedule: cosine
data:
  cache: outputs/smolvla_cache
  d_max: 20
  chunk_size: 50
  cameras: null
  eval_episodes: 10
  action_space: absolute   # the dataset's actions (checked against its robot_type when known)
adapter:
  rollforward: {mode: absolute}
  hidden: 256
  motion_dim: 128
  motion_layers: 2
  motion_heads: 4
  synth_dim: 128
  fuse_blocks: 2
  scm_hidden: 256
  scm_layers: 3
  scm_context: true   # the SCM also sees s[g] and the last command increment (follower lag)
loss:
  state: 1.0
  obs: 1.0
  policy: 10.0
  cosine: 0.0
  tau_min: 0.1
  tau_max: 0.9
policy:
  backend: smolvla
  checkpoint: checkpoints/smolvla
  options: {}   # the instruction of each tuple comes from the cache (the dataset's tasks)
eval:
  batches: 16
  batch_size: 64
