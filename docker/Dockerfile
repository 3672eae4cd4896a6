# rbot on a real ROS 2 Jazzy host (apt ROS from the official image).
# Here the suite runs on PyPI wheels instead; this image is for robots and CI machines with Docker.
#   docker build -f docker/Dockerfile -t rbot:jazzy .
#   docker run --rm -it --net=host rbot:jazzy bash -lc "make demo"
# (the tests and the demo read the real scans from the repository's data/pcl; RBOT_DATA_DIR overrides it).
FROM ros:jazzy-ros-base

ARG DEBIAN_FRONTEND=noninteractive
RUN apt-get update && apt-get install -y --no-install-recommends \
        python3-venv python3-pip python3-numpy python3-scipy python3-yaml python3-defusedxml python3-tqdm \
        python3-matplotlib python3-colcon-common-extensions \
        ros-jazzy-sensor-msgs ros-jazzy-geometry-msgs ros-jazzy-diagnostic-msgs \
        ros-jazzy-rosbag2 ros-jazzy-rosbag2-storage-mcap ros-jazzy-tf2-ros ros-jazzy-launch-ros \
        libusb-1.0-0 libgomp1 make git \
    && rm -rf /var/lib/apt/lists/*

WORKDIR /opt/rbot
COPY . /opt/rbot
# tools/setup.sh sees /opt/ros/jazzy, makes the venv with --system-site-packages and skips the ros-* wheels.
RUN bash -lc "source /opt/ros/jazzy/setup.bash && bash tools/setup.sh"
RUN echo 'source /opt/ros/jazzy/setup.bash && source /opt/rbot/ros2_ws/install/setup.bash' >> /root/.bashrc
ENV ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST
CMD ["bash", "-lc", "make test"]
