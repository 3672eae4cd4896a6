"""rbot_msgs_py: Conversions between ROS 2 messages or files and numpy arrays, and mcap bag record/play/info tools."""
