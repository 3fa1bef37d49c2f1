cmake_minimum_required(VERSION 3.16)
project(gra_ros_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(shape_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/ObjectMesh.msg"
  "msg/ObjectPoses.msg"
  "msg/GraspableSurface.msg"
  "msg/GraspableSurfaceArray.msg"
  "msg/Grasp.msg"
  "msg/EndEffectorReport.msg"
  "srv/SelectEndEffector.srv"
  DEPENDENCIES std_msgs geometry_msgs shape_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
