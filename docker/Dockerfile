# rbot for robots and CI machines with Docker: ROS 2 Jazzy from the official image, rbot as a colcon overlay.
# Not built in rbot's own CI (no Docker there); tests/test_dockerfile.py checks the properties below in this text.
#
#   docker build -f docker/Dockerfile -t rbot:jazzy .
#   docker run --rm --net=host rbot:jazzy ros2 run rbot_kinematics fk_node
#   docker run --rm --net=host rbot:jazzy ros2 launch rbot_bringup bringup.launch.py sim:=true
#
# Discovery: the image sets no ROS_AUTOMATIC_DISCOVERY_RANGE / ROS_DOMAIN_ID, so it talks to the robot's network as
# any ROS 2 node does; pass `-e ROS_DOMAIN_ID=..` or `-e ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST` at `docker run`.
# numpy: the system's python3-numpy (1.26 on Ubuntu 24.04), which /opt/ros/jazzy's message modules are built
# against; pip never installs numpy here (docker/requirements-pip.txt). tf2_msgs is the system's ros-jazzy-tf2-msgs
# (rosdep), never the interfaces/ build the PyPI-wheel setup uses.

# Pinned base: distribution, variant and Ubuntu release in the tag (pin the digest too where the registry allows).
ARG ROS_BUILD_IMAGE=ros:jazzy-ros-base-noble
ARG ROS_RUNTIME_IMAGE=ros:jazzy-ros-core-noble

# ---------------------------------------------------------------------------------------------------- build stage
FROM ${ROS_BUILD_IMAGE} AS build
ARG DEBIAN_FRONTEND=noninteractive
SHELL ["/bin/bash", "-o", "pipefail", "-c"]
WORKDIR /opt/rbot/ws
COPY src/ src/
COPY docker/requirements-pip.txt /opt/rbot/requirements-pip.txt

# Every dependency the package.xml files declare, by rosdep (pip-only keys go to the pip step below instead), and
# the list of the apt packages the runtime stage needs (exec dependencies only: no compilers, no test peers).
RUN apt-get update \
    && apt-get install -y --no-install-recommends python3-venv python3-pip \
    && (rosdep init || true) \
    && rosdep update --rosdistro "${ROS_DISTRO}" \
    && PIP_KEYS="$(rosdep keys --from-paths src --ignore-src | grep -e '-pip$' | tr '\n' ' ' || true)" \
    && rosdep install --from-paths src --ignore-src -y --rosdistro "${ROS_DISTRO}" --skip-keys "${PIP_KEYS}" \
    && rosdep install --from-paths src --ignore-src --simulate --reinstall --rosdistro "${ROS_DISTRO}" \
         --dependency-types exec --skip-keys "${PIP_KEYS}" \
       | sed -n 's/^ *\(sudo -H \)\?apt-get install -y \(.*\)$/\2/p' | tr ' ' '\n' | sort -u > /opt/rbot/apt-exec.txt \
    && rm -rf /var/lib/apt/lists/*

# The pip-only packages in a venv that sees the system's site-packages, so pip finds numpy installed and leaves it:
# a constraint pins numpy to the system's version, and the build fails if numpy landed in the venv anyway.
RUN python3 -c "import numpy; print('numpy==' + numpy.__version__)" > /tmp/numpy-constraint.txt \
    && python3 -m venv --system-site-packages /opt/rbot/pip \
    && /opt/rbot/pip/bin/pip install --no-cache-dir --constraint /tmp/numpy-constraint.txt \
         -r /opt/rbot/requirements-pip.txt \
    && ! ls -d /opt/rbot/pip/lib/python3*/site-packages/numpy 2>/dev/null

# The overlay: a plain (not symlinked) install.
RUN source "/opt/ros/${ROS_DISTRO}/setup.bash" \
    && colcon build --install-base /opt/rbot/install \
    && rm -rf build log

# -------------------------------------------------------------------------------------------------- runtime stage
# ros-core: no compilers, no colcon, no rosdep; only the exec dependencies rosdep listed, the overlay and the pip-only
# packages are copied in.
FROM ${ROS_RUNTIME_IMAGE} AS runtime
ARG DEBIAN_FRONTEND=noninteractive
COPY --from=build /opt/rbot/apt-exec.txt /tmp/apt-exec.txt
RUN apt-get update \
    && xargs -a /tmp/apt-exec.txt apt-get install -y --no-install-recommends \
    && rm -rf /var/lib/apt/lists/* /tmp/apt-exec.txt
COPY --from=build /opt/rbot/install /opt/rbot/install
COPY --from=build /opt/rbot/pip /opt/rbot/pip
COPY docker/entrypoint.sh /opt/rbot/entrypoint.sh
# The real scans the simulator and the demo read (rbot_msgs_py.data looks in $RBOT_DATA_DIR).
COPY data/pcl /opt/rbot/data/pcl
ENV RBOT_DATA_DIR=/opt/rbot/data/pcl
# The pip-only packages' site-packages (the build stage's venv; Ubuntu 24.04's python3.12). /usr/bin/python3 runs
# the nodes, so the system numpy and rclpy come first from /usr/lib and /opt/ros.
ENV PYTHONPATH=/opt/rbot/pip/lib/python3.12/site-packages

RUN useradd --create-home --shell /bin/bash rbot
USER rbot
WORKDIR /home/rbot
ENTRYPOINT ["/opt/rbot/entrypoint.sh"]
CMD ["ros2", "launch", "rbot_bringup", "bringup.launch.py"]
