cmake_minimum_required(VERSION 3.8)
project(bin_picking_interfaces)

find_package(ament_cmake REQUIRED)
find_package(rosidl_default_generators REQUIRED)
find_package(builtin_interfaces REQUIRED)
find_package(std_msgs REQUIRED)
find_package(geometry_msgs REQUIRED)
find_package(trajectory_msgs REQUIRED)
find_package(sensor_msgs REQUIRED)
find_package(action_msgs REQUIRED)

rosidl_generate_interfaces(${PROJECT_NAME}
  "msg/Grasp.msg"
  "msg/Basket.msg"
  "msg/ObjectState.msg"
  "srv/PlanGrasps.srv"
  "srv/DetectBasket.srv"
  "srv/ExecuteGrasp.srv"
  "srv/ResetScene.srv"
  "srv/Capture.srv"
  "srv/SceneState.srv"
  "action/EmptyBasket.action"
  DEPENDENCIES builtin_interfaces std_msgs geometry_msgs sensor_msgs action_msgs trajectory_msgs
)

ament_export_dependencies(rosidl_default_runtime)
ament_package()
