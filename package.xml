<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>cbf_safety</name>
  <version>0.1.0</version>
  <description>
    Control Barrier Function safety filter that keeps an industrial arm away from a tracked
    person or object, online: obstacle tracker, delay predictor, QP safety filter (ProxQP),
    nominal task and a simulated FANUC-like driver as rclpy nodes, plus the simulated examples
    of "Safety and Efficiency in Robotics: the Control Barrier Functions Approach" (IEEE RAM 2022).
  </description>
  <maintainer email="cbf-safety@example.com">cbf_safety developers</maintainer>
  <license>Apache-2.0</license>

  <!-- Keep in step with install_requires in setup.py (test/test_package_metadata.py checks). -->
  <exec_depend>rclpy</exec_depend>
  <exec_depend>builtin_interfaces</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>geometry_msgs</exec_depend>
  <exec_depend>rcl_interfaces</exec_depend>
  <exec_depend>rosgraph_msgs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>trajectory_msgs</exec_depend>
  <exec_depend>visualization_msgs</exec_depend>
  <exec_depend>pinocchio</exec_depend>
  <exec_depend>proxsuite</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>
  <!-- mcap (the MCAP reader) and daqp have no rosdep key (rosdistro rosdep/*.yaml, checked
       2026-12): pip install mcap daqp after rosdep; setup.py lists them. -->
  <exec_depend>python3-rosbags-pip</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>
  <test_depend>python3-flake8</test_depend>
  <test_depend>pydocstyle</test_depend>
  <test_depend>python3-colcon-common-extensions</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
