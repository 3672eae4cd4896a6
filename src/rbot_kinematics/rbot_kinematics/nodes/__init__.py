"""ROS 2 nodes of rbot_kinematics (the only part of the package that imports rclpy)."""
