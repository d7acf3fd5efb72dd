<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>aan_core</name>
  <version>0.1.0</version>
  <description>ROS-free core of the iterative assist-as-needed controller (Cao et al. 2021): robot model,
    impedance laws, stiffness update, force observer, trial protocol, scenarios, offline runner.</description>
  <maintainer email="rehab@example.org">Rehab AAN team</maintainer>
  <license>Apache-2.0</license>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>
  <!-- patient.profile replay reads MCAP bags (aan_core.replay) -->
  <exec_depend>python3-mcap</exec_depend>
  <exec_depend>python3-mcap-ros2-support</exec_depend>
  <!-- ./rehab benchmark runs a cohort's chunks as tasks on Dask (aan_core.benchmark) -->
  <exec_depend>python3-dask</exec_depend>
  <exec_depend>python3-distributed</exec_depend>

  <test_depend>python3-pytest</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
