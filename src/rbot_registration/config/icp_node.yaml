# icp_node parameters, tuned for a (decimated) Kinect depth stream against a Kinect scan as the model.
# Run: icp_node --ros-args --params-file icp_node.yaml -p model_path:=/path/to/model.pcd
icp_node:
  ros__parameters:
    model_path: ""            # .pcd/.ply cloud or .stl/.ply/.obj mesh; empty: the latched ~/model PointCloud2
    model_frame_id: ""
    method: point_to_plane
    max_correspondence_distance: 0.05
    max_iterations: 30
    tolerance: 1.0e-12
    transform_epsilon: 1.0e-06
    voxel_size: 0.0
    downsample_target: false
    trim_fraction: 1.0
    kernel: none
    kernel_scale: 0.0
    normal_k: 30
    normal_radius: 0.0
    initial_guess: [0.0, 0.0, 0.0, 0.0, 0.0, 0.0]   # x y z roll pitch yaw, or 16 values (4x4 row-major)
    tracking: true
    constant_velocity: true   # start from the last good pose moved on at the last frame-to-frame motion
    association: projective   # organized pinhole depth frames (a camera driver's): rbot_registration.projective;
                              # other scans and settings (point_to_point, gicp, trimming) take nearest
    min_fitness: 0.3
    publish_aligned: false
    publish_tf: false         # broadcast the result on /tf
    invert_tf: false          # true: scan frame (or base_frame) -> model, so the camera keeps its parent
    base_frame: ""            # empty: the scan frame moves; else this frame's pose (its link to the scan from /tf)
