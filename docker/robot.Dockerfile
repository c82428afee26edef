# The robot's policy node in a ROS 2 Jazzy container (Ubuntu 24.04, Python 3.12), for a Jetson
# on JetPack 4-6 (Ubuntu 18.04-22.04, where Jazzy has no binary packages) or any arm64 host.
#
#   docker build -f docker/robot.Dockerfile -t mrnav-robot .
#   docker run --rm --network host --ipc host -e ROS_DOMAIN_ID=0 mrnav-robot 1
#
# Host networking and a shared IPC namespace let Fast DDS discover the mocap, the other robots
# and the lidar driver on the subnet; ROS_DOMAIN_ID must match the team's. If the lidar driver
# runs in this container too, pass its serial device: --device /dev/ttyUSB0. The argument is
# the robot's id (robot<id>) followed by any extra --ros-args of scripts/robot.sh.
FROM ros:jazzy-ros-base

# The runtime from the distribution where it exists: the image's ros_core already has rclpy
# and every message package the node uses (common_interfaces); numpy and PyYAML from Ubuntu.
RUN apt-get update \
    && apt-get install -y --no-install-recommends \
        python3-numpy=1:1.26.* \
        python3-yaml=6.0.* \
        python3-pip=24.0* \
    && rm -rf /var/lib/apt/lists/*

# onnxruntime has no Ubuntu package, and colcon is pinned as in requirements/: both from pip
# (Ubuntu 24.04 marks its Python as externally managed, hence --break-system-packages).
RUN pip3 install --no-cache-dir --break-system-packages \
        onnxruntime==1.32.0 colcon-common-extensions==0.3.0 "setuptools<80"

WORKDIR /ws/src/mrnav_ros
COPY package.xml setup.py setup.cfg pyproject.toml ./
COPY resource ./resource
COPY mrnav_ros ./mrnav_ros
COPY config ./config
COPY models ./models
COPY scripts ./scripts
COPY docker/robot-entrypoint.sh /usr/local/bin/robot-entrypoint.sh

SHELL ["/bin/bash", "-o", "pipefail", "-c"]
WORKDIR /ws
RUN source /opt/ros/jazzy/setup.bash \
    && colcon build --packages-select mrnav_ros \
    && rm -rf build log

ENV MRNAV_NO_VENV=1 MRNAV_PY=python3
ENTRYPOINT ["/usr/local/bin/robot-entrypoint.sh"]
CMD ["1"]
