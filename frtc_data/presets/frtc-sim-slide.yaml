# frtc's built-in MuJoCo push scene with relative joint actions and a sliding puck (frtc-data record-sim --scene push-slide).
# Use:  frtc-data record-sim --scene push-slide --operator steady --episodes 20 --output rec/ &&
#       frtc-data convert rec/episode_* --preset frtc-sim-slide --output data/sim-slide
# The recordings are the frtc-sim topic layout (docs/sim.md). The action is the leader's joint
# targets minus the follower's joints at the same tick: the arm executes `target = joints + action`
# (like LIBERO's delta end-effector control), so a chunk executed from a stale start replays motion
# that has already happened. `frtc-data replay` picks the control from robot_type.
# Action space: delta joints (targets minus measured joints) -> adapter roll-forward `delta`
# (gain: auto: the lagging servo moves part of the way per step).
fps: 30
robot_type: frtc_sim_push_slide
task: "push the red puck onto the green disc"
clock: header
on_stale: error
features:
  observation.images.scene: {topic: /cam_scene/color/image_raw/compressed}
  observation.images.wrist: {topic: /cam_wrist/color/image_raw/compressed}
  observation.state: [{topic: /follower/joint_states, field: position}]
  action: [{topic: /leader/joint_states, field: position, relative_to: observation.state}]
  sim.success: [{topic: /sim/success, field: data}]
  sim.initial_state: [{topic: /sim/initial_state, field: data, latched: true}]
