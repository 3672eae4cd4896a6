# paired_registration_node parameters. Run: paired_registration_node --ros-args --params-file paired_registration_node.yaml
paired_registration_node:
  ros__parameters:
    method: kabsch            # kabsch | horn
    with_scale: false
    min_points: 3
    max_fre: 0.001            # m; a result above it is flagged in /diagnostics and not published on ~/transform
    degeneracy_tolerance: 1.0e-06
    fle: 0.000433             # m RMS (sqrt(3) * 0.25 mm per axis) for the expected TRE; 0 = off
    target_points: [0.0, 0.0, 0.1]   # model-frame points where the expected TRE is reported
    model_points: ""          # .csv/.pcd/.ply; empty: the latched ~/model PoseArray
    output_frame_id: ""       # empty: the model's frame_id
    child_frame_id: ""        # empty: the measurement's frame_id
    qos_depth: 50             # read-only: queue depth of ~/measured and ~/measured_cloud (sensor QoS)
    publish_tf: false         # broadcast the result on /tf
    invert_tf: false          # true: measurement frame (or base_frame) -> model, so the tracker keeps its parent
    base_frame: ""            # empty: the measurement frame moves; else this frame's pose
    marker_diameter: 0.01     # m, ~/markers sphere size
