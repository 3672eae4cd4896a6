"""rbot_msgs_py: conversions between ROS 2 messages or files and numpy arrays, and the nodes' shared plumbing."""
