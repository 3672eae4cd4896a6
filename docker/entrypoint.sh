#!/bin/bash
# Source ROS 2 Jazzy and the rbot overlay, then run the command: `docker run IMAGE ros2 run rbot_kinematics fk_node`.
# Non-interactive shells never read .bashrc, so the image must not rely on it.
set -e
source "/opt/ros/${ROS_DISTRO:-jazzy}/setup.bash"
source /opt/rbot/install/setup.bash
exec "$@"
