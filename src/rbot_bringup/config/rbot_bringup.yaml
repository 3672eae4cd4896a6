# All of rbot in one process:  rbot-bringup rbot_bringup.yaml
# (the same file works for each node alone: NODE --ros-args --params-file rbot_bringup.yaml)
# Inputs: /joint_states, /robot_description, /tracker/fiducials, /tracker/model_fiducials, /camera/depth/points,
# /camera/depth/model_points (rbot-bringup wires them; rbot_bringup.bringup.CONVENTIONAL_INPUTS).
fk_node:
  ros__parameters:
    robot_description: ""     # empty with model_path empty: take the URDF from the latched /robot_description
    model_path: ""
    base_frame: base_link
    tip_frame: tool0
    publish_frequency: 0.0
    twist_frame: body
paired_registration_node:
  ros__parameters:
    method: kabsch
    with_scale: false
    max_fre: 0.001
    fle: 0.000433
    target_points: [0.0, 0.0, 0.1]
icp_node:
  ros__parameters:
    model_path: ""            # empty: the latched /camera/depth/model_points (rbot-sim's); or a scan or mesh file
    method: point_to_plane
    max_correspondence_distance: 0.05
    max_iterations: 30
    tracking: true
    min_fitness: 0.3
