"""ROS 2 nodes of rbot_calibration (they import rclpy; the core does not)."""
