# FutureRTC adapter for a frozen LeRobot pi0.5 on LIBERO (delta end-effector actions, GPU).
#
# Launch:  frtc-train recipes/pi05_libero_adapter.yaml data.cache=CACHE policy.checkpoint=CKPT
#          (torchrun as in recipes/pi05_adapter.yaml; train.batch_size is the global batch)
# Assumes: CKPT is a local pi0.5 `pretrained_model` folder fine-tuned on LIBERO (no hub access;
#          pass policy.options.tokenizer=DIR, a local PaliGemma tokenizer folder), CACHE was
#          written by
#          `frtc-data cache-latents DATASET --encoder pi05 --checkpoint CKPT --dtype bfloat16`
#          (256 x 2048 latents per camera) from a LeRobot LIBERO dataset: 8-D state
#          [eef position (m), eef axis-angle (rad), 2 gripper finger positions], 7-D action
#          [position delta, axis-angle delta, gripper], normalised to [-1, 1] as LIBERO's OSC_POSE
#          controller reads them (x 0.05 m, x 0.5 rad per unit).
# Action space: delta end-effector (roll-forward `delta_pose` with position_scale/rotation_scale).
#          Paper: Adam, lr 3e-4 cosine to 1e-6, batch 128, 200k steps, lambda 10, d ~ U[1, 20].
kind: adapter
output_dir: outputs/pi05_libero_adapter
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
  cache: outputs/pi05_libero_cache
  d_max: 20
  chunk_size: 50
  cameras: null
  eval_episodes: 10
  action_space: delta_pose   # LIBERO: normalised end-effector deltas (robot_type libero checks it)
adapter:
  rollforward:
    mode: delta_pose
    position_state: [0, 1, 2]    # state: [eef xyz (m), eef axis-angle (rad), gripper qpos x2]
    position_action: [0, 1, 2]   # action = [d xyz, d axis-angle, gripper], each in [-1, 1]
    rotation_state: [3, 4, 5]
    rotation_action: [3, 4, 5]
    rotation: axis_angle
    frame: world                 # robosuite's OSC_POSE composes the increment in the world frame
    position_scale: 0.05         # OSC_POSE output_max: 1 action unit = 0.05 m ...
    rotation_scale: 0.5          # ... and 0.5 rad, so s + 0.05 * sum(a) adds metres to metres
  hidden: 256
  motion_dim: 128
  motion_layers: 2
  motion_heads: 4
  synth_dim: 128
  fuse_blocks: 2
  scm_hidden: 256
  scm_layers: 3
  scm_context: false   # the paper's SCM; the gripper (a -1/1 command) is left to it
loss:
  state: 1.0
  obs: 1.0
  policy: 10.0
  cosine: 0.0
  tau_min: 0.1
  tau_max: 0.9
policy:
  backend: pi05
  checkpoint: checkpoints/pi05
  options: {}   # the instruction of each tuple comes from the cache (the dataset's tasks)
eval:
  batches: 16
  batch_size: 64
