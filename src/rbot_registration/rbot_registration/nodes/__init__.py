"""ROS 2 nodes of rbot_registration and the composed bringup (the only part of the package that imports rclpy)."""
