cmake_minimum_required(VERSION 3.8)
project(isochron_msgs)
find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Tick.msg"
  "srv/SetFloat64.srv"
  DEPENDENCIES std_msgs)
ament_package()
