<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>mrnav_ros</name>
  <version>0.1.0</version>
  <description>
    Learned decentralized multi-robot navigation with connectivity (Lin, Yang, Zheng, Cheng):
    a ROS-free core, a batched simulator, an offline PPO trainer and ROS 2 Jazzy nodes that run
    the exported ONNX policy on each robot.
  </description>
  <maintainer email="mrnav-maintainers@example.com">mrnav_ros maintainers</maintainer>
  <license>Apache-2.0</license>

  <!-- Robot-side runtime: rclpy, messages, numpy, pyyaml, onnxruntime. No torch, no numba
       (those are for simulation and training only; see requirements/*.txt). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>nav_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <!-- onnxruntime: a rosdep pip key (rosdep installs the PyPI wheel `onnxruntime`, which has
       CPU builds for x86_64 and aarch64, e.g. a Jetson's arm64 container). The same pinned
       wheel is in requirements/robot.txt for installs without rosdep. -->
  <exec_depend>python3-onnxruntime-pip</exec_depend>

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
