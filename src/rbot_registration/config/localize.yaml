# icp_node against a saved map (localize.launch.py): icp_node's parameters, set for tracking a
# depth camera in a prior map. Run: ros2 launch rbot_registration localize.launch.py map_path:=/path/to/map.ply
icp_node:
  ros__parameters:
    method: point_to_plane
    max_correspondence_distance: 0.0   # 0: 20 median point spacings of the map (so that a lost scan shows)
    max_iterations: 30
    tracking: true                     # each scan starts from the last good pose
    constant_velocity: true
    min_fitness: 0.3                   # a scan is good when converged, this fraction matched, and the RMSE small
    publish_tf: true                   # map -> camera (or -> base_frame)
    invert_tf: false
    recovery: last_good                # lost: restart from last_good or initial_guess; ~/initialpose at any time
    lost_after: 5
