# fk_node parameters (standard ROS 2 params file). Run: fk_node --ros-args --params-file fk_node.yaml
fk_node:
  ros__parameters:
    model_path: ur5e          # or a .urdf / .yaml; leave robot_description empty to use it
    robot_description: ""     # URDF string (wins over model_path); both empty: the latched /robot_description topic
    base_frame: base_link
    tip_frame: tool0
    frame_prefix: ""
    publish_frequency: 0.0    # 0 = publish for every JointState
    twist_frame: body         # body: V_b in tool0; space: V_s in base_link
    qos_depth: 1000           # read-only: queue depth of joint_states and the outputs
