<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>rehab_bringup</name>
  <version>0.2.0</version>
  <description>Bringing the AAN graph up: the composed-process executable and its node registry, sessions (processes, the supervisor node, the run), the demo and the graph's Fast DDS profile.</description>
  <maintainer email="rehab@example.org">Rehab AAN team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>rclpy</exec_depend>
  <exec_depend>rehab_interfaces</exec_depend>
  <exec_depend>ament_index_python</exec_depend>
  <exec_depend>aan_core</exec_depend>
  <exec_depend>rehab_runtime</exec_depend>
  <exec_depend>rehab_bag</exec_depend>
  <exec_depend>robot_sim_node</exec_depend>
  <exec_depend>aan_controller</exec_depend>
  <exec_depend>patient_emulator</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>lifecycle_msgs</exec_depend>
  <exec_depend>std_msgs</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
