# AgileX Cobot Magic / ALOHA bimanual rig (two 6-DoF arms + grippers, three cameras).
# Use:  frtc-data convert episode_*.bag --preset aloha --output data/aloha
# Assumes the stock cobot_magic / aloha-ros topics: sensor_msgs/Image cameras on
# /camera_{f,l,r}/color/image_raw, follower ("puppet") arms as sensor_msgs/JointState on
# /puppet/joint_{left,right} (the state) and leader ("master") arms on /master/joint_{left,right}
# (the action), 7 values per arm (6 joints + gripper). Override any key with --mapping, e.g. a
# file holding only `fps: 50` or `features: {observation.images.cam_high: {topic: ..., resize: [240, 320]}}`.
# Action space: absolute joint targets (leader arms) -> adapter roll-forward `absolute`, with
# adapter.scm_context: true (the followers lag; recipes/smolvla_adapter.yaml, pi05_adapter.yaml).
fps: 30
robot_type: aloha
task: "bimanual manipulation"
clock: header
on_stale: hold
features:
  observation.images.cam_high: {topic: /camera_f/color/image_raw}
  observation.images.cam_left_wrist: {topic: /camera_l/color/image_raw}
  observation.images.cam_right_wrist: {topic: /camera_r/color/image_raw}
  observation.state:
    - {topic: /puppet/joint_left, field: position}
    - {topic: /puppet/joint_right, field: position}
  action:
    - {topic: /master/joint_left, field: position}
    - {topic: /master/joint_right, field: position}
