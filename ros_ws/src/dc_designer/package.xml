<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>dc_designer</name>
  <version>0.1.0</version>
  <description>Data-conforming robust LQR design core (statistics, vertices, hull, SDPs, certificate), the designer node, the offline tools and the live loop launch file.</description>
  <maintainer email="dev@dc-control.invalid">dc-control developers</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>dc_common</exec_depend>
  <exec_depend>dc_plant</exec_depend>
  <exec_depend>dc_controller</exec_depend>
  <exec_depend>rclpy</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>std_srvs</exec_depend>
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>launch</exec_depend>
  <exec_depend>launch_ros</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-tqdm</exec_depend>

  <!-- pip: cvxpy clarabel rosbags distributed (no rosdep key installs the pinned versions; the README
       gives the pip command, requirements.txt the versions and hashes) -->
  <!-- pip test: mcap mcap_ros2 (the independent MCAP reader of the round-trip tests) -->

  <test_depend>ament_flake8</test_depend>
  <test_depend>ament_pep257</test_depend>
  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-psutil</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
