# frtc's built-in MuJoCo push scene (frtc-data record-sim): a 4-DoF arm, a scene and a wrist camera.
# Use:  frtc-data record-sim --episodes 20 --output rec/ && frtc-data convert rec/episode_* --preset frtc-sim --output data/sim
# Assumes record-sim's topic layout (docs/sim.md): JPEG sensor_msgs/CompressedImage cameras,
# follower and leader sensor_msgs/JointState at 100 Hz (joints shoulder, elbow, lift, wrist),
# std_msgs/Bool /sim/success per tick and the latched std_msgs/Float64MultiArray /sim/initial_state
# (the vector frtc_data.sim.SimEnv.reset(initial_state=...) takes). Images keep the recorded size;
# add `resize: [H, W]` through --mapping to change it. `frtc-data replay` reads sim.initial_state
# and sim.success from the dataset.
# Action space: absolute joint targets (leader arm) -> adapter roll-forward `absolute`.
fps: 30
robot_type: frtc_sim_push
task: "push the red puck onto the green disc"
clock: header
on_stale: error
features:
  observation.images.scene: {topic: /cam_scene/color/image_raw/compressed}
  observation.images.wrist: {topic: /cam_wrist/color/image_raw/compressed}
  observation.state: [{topic: /follower/joint_states, field: position}]
  action: [{topic: /leader/joint_states, field: position}]
  sim.success: [{topic: /sim/success, field: data}]
  sim.initial_state: [{topic: /sim/initial_state, field: data, latched: true}]
