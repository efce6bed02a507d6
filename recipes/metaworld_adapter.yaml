# FutureRTC adapter for the demo policy trained on MetaWorld push-v3 expert episodes, validated in
# MetaWorld after training (CPU; docs/metaworld.md).
#
# Launch:  frtc-train recipes/metaworld_adapter.yaml
#          (another MetaWorld task: record, train and cache it as below, then pass its paths and
#          `validate.env=metaworld:TASK`)
# Assumes: pip install "frtc[metaworld]"; the scripted expert's episodes recorded, the demo policy
#          trained on them and its encoder's latents cached:
#            frtc-data record-env --env metaworld:push-v3 --episodes 200 --output outputs/mw_data \
#              --size 64 64 --noise 0.1 --workers 2
#            frtc-train recipes/demo_policy.yaml output_dir=outputs/mw_policy \
#              data.dataset=outputs/mw_data data.cameras=[corner2] 'data.aux=[]' model.relative=false
#            frtc-data cache-latents outputs/mw_data --encoder demo \
#              --checkpoint outputs/mw_policy/model --output outputs/mw_cache
#          The demo policy's chunk is H = 16 actions.
# After training, the validate: section runs `frtc-train validate --env metaworld:push-v3` on the
# export (all ten modes x delays 4 8 x 10 episodes, about 20 min on 2 cores: rendering dominates);
# validate.enabled=false skips it.
# Action space: relative end-effector moves (dx dy dz in [-1, 1], 1 cm per unit, and the gripper
#          effort): roll-forward `delta` on the hand position (state and action dims 0-2), its
#          gain fitted (`gain: auto`); the gripper is left to the State Correction.
kind: adapter
output_dir: outputs/mw_adapter
seed: 0
resume: auto
device: auto
precision: auto
train:
  steps: 3000
  batch_size: 64
  grad_clip: 1.0
  log_every: 25
  checkpoint_every: 500
  keep_checkpoints: 2
  eval_every: 500
  num_workers: 0
optim:
  name: adam
  lr: 3.0e-4
  final_lr: 1.0e-6
  warmup_steps: 100
  schedule: cosine
data:
  cache: outputs/mw_cache
  d_max: 8
  chunk_size: 16
  cameras: null
  eval_episodes: 6
adapter:
  rollforward: {mode: delta, gain: auto, state_dims: [0, 1, 2], action_dims: [0, 1, 2]}
  hidden: 64
  motion_dim: 64
  motion_layers: 2
  motion_heads: 4
  synth_dim: 32
  fuse_blocks: 1
  scm_hidden: 64
  scm_layers: 3
  scm_context: true   # as recipes/demo_adapter.yaml (and the MetaWorld demo) train it
loss:
  state: 1.0
  obs: 1.0
  policy: 1.0
  readout: 1.0  # L_readout: the latent error through the demo policy's own readout
policy:
  backend: demo
  checkpoint: outputs/mw_policy/model
eval:
  batches: 8
  batch_size: 64
validate:   # after training: closed-loop asynchronous execution in MetaWorld (validate --env)
  env: metaworld:push-v3
  # task: Push the puck to a goal                     # default: the env's own (LeRobot's)
  delays: [4, 8]
  episodes: 10
  workers: 2
  execute: 8
