<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dc_plant</name>
  <version>0.1.0</version>
  <description>Simulated plants (the paper example, linear and MuJoCo models) for the dc-control stack, and the plant node.</description>
  <maintainer email="dev@dc-control.invalid">dc-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>dc_common</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>

  <!-- pip: mujoco (the MuJoCo plants, dc_plant/model/mujoco_plant.py; no rosdep key installs
       the pinned version; the README gives the pip command, requirements.txt the versions and
       hashes) -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-scipy</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
