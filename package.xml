<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>gra_ros</name>
  <version>0.1.0</version>
  <description>
    Geometric Reachability Analysis (Azizi et al.): where on each object of a cluttered scene each end-effector
    can grasp. Adaptive surface clustering, surface pruning and motion-constraint-graph constraint satisfaction,
    grasp generation, grasp-database pruning and end-effector selection, as an rclpy node.
  </description>
  <maintainer email="gra-ros@example.com">gra_ros maintainers</maintainer>
  <license>BSD-3-Clause</license>

  <depend>rclpy</depend>
  <depend>std_msgs</depend>
  <depend>geometry_msgs</depend>
  <depend>shape_msgs</depend>
  <depend>visualization_msgs</depend>
  <depend>diagnostic_msgs</depend>
  <depend>gra_ros_interfaces</depend>

  <exec_depend>python3-numpy</exec_depend>
  <exec_depend>python3-scipy</exec_depend>
  <exec_depend>python3-yaml</exec_depend>
  <exec_depend>python3-shapely</exec_depend>
  <exec_depend>python3-trimesh-pip</exec_depend>
  <exec_depend>python-fcl-pip</exec_depend>
  <exec_depend>python3-numba</exec_depend>
  <exec_depend>python3-matplotlib</exec_depend>

  <test_depend>python3-pytest</test_depend>
  <test_depend>python3-hypothesis</test_depend>

  <export>
    <build_type>ament_python</build_type>
  </export>
</package>
