# FutureRTC adapter for the built-in simulated push scene and the demo policy (CPU, minutes).
#
# Launch:  frtc-train recipes/demo_adapter.yaml
#          (e.g. `frtc-train recipes/demo_adapter.yaml train.steps=500` for a quick look)
# Assumes: the demo policy was trained with `frtc-train recipes/demo_policy.yaml` (its exported
#          folder is outputs/demo_policy/model) and the simulated dataset was cached with that
#          policy's encoder:
#            frtc-data record-sim --episodes 400 --size 64 64 --workers 2 --output outputs/sim_rec
#            frtc-data convert outputs/sim_rec/episode_* --preset frtc-sim --output outputs/sim_data
#            frtc-data cache-latents outputs/sim_data --encoder demo \
#              --checkpoint outputs/demo_policy/model --output outputs/sim_cache
#          Actions are absolute leader-arm joint targets of the 4 follower joints (absolute
#          roll-forward); the demo policy's chunk is H = 16 actions. For the push-relative scene
#          (--preset frtc-sim-relative: actions relative to the joints) add
#          `adapter.rollforward.mode=delta adapter.rollforward.gain=auto`, as `make demo` does.
# After training, the validate: section below runs `frtc-train validate` on the export (all ten
# modes x delays 2 4 6 8 x 50 episodes, ~4.5 min on 2 cores); validate.enabled=false skips it.
# Action space: absolute joint targets (`push` scene, roll-forward `absolute`); the push-relative
#          scene records joint targets relative to the joints: roll-forward `delta` (gain auto).
kind: adapter
output_dir: outputs/demo_adapter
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
  cache: outputs/sim_cache
  d_max: 8
  chunk_size: 16
  cameras: null
  eval_episodes: 6
adapter:
  rollforward: {mode: absolute}
  hidden: 64
  motion_dim: 64
  motion_layers: 2
  motion_heads: 4
  synth_dim: 32
  fuse_blocks: 1
  scm_hidden: 64
  scm_layers: 3
  scm_context: true   # the SCM also sees s[g] and the last command increment: the sim's follower
                      # lags its leader-arm targets (docs/decisions.md, "State correction context")
loss:
  state: 1.0
  obs: 1.0
  policy: 1.0   # the paper's lambda is 10; on this small scene 10 trades latent error at
                # delays 1-2 for policy agreement (docs/decisions.md, "demo adapter lambda")
  readout: 1.0  # L_readout: the latent error through the demo policy's own readout; with it
                # the full loss reaches the oracle, without it L_policy costs 3-9 points
                # (docs/decisions.md 50; the demo's ablation sets it to 0 with loss.policy)
policy:
  backend: demo
  checkpoint: outputs/demo_policy/model
eval:
  batches: 8
  batch_size: 64
validate:   # after training: closed-loop asynchronous execution in MuJoCo (frtc-train validate)
  delays: [2, 4, 6, 8]
  episodes: 50
  workers: 2
  execute: 8
