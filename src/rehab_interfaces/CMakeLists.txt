cmake_minimum_required(VERSION 3.16)
project(rehab_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(diagnostic_msgs REQUIRED)
find_package(rcl_interfaces REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/TrialCommand.msg"
  "msg/TrialEvent.msg"
  "msg/TrialSummary.msg"
  "msg/TrialStatus.msg"
  "msg/SafetyEvent.msg"
  "msg/StiffnessStamped.msg"
  "srv/StartTrial.srv"
  "srv/EndSession.srv"
  "action/RunTrial.action"
  DEPENDENCIES builtin_interfaces std_msgs diagnostic_msgs rcl_interfaces
)

# The interface wheels' exported Python targets name the wheel builder's include directories, which do
# not exist on this machine (ament's generate step then fails); our own target gets this interpreter's.
include(cmake/wheel_include_dirs.cmake)
rehab_clear_wheel_include_dirs(builtin_interfaces std_msgs diagnostic_msgs rcl_interfaces geometry_msgs service_msgs action_msgs unique_identifier_msgs)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
