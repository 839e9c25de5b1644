<?xml version="1.0"?>
<?xml-model href="http://download.ros.org/schema/package_format3.xsd" schematypens="http://www.w3.org/2001/XMLSchema"?>
<package format="3">
  <name>densepcr</name>
  <version>0.1.0</version>
  <description>Dense 3-D point clouds of objects from one camera image (the DensePCR pyramid network), published at every level as sensor_msgs/PointCloud2, with iceoryx2, MCAP and Rerun outputs.</description>
  <maintainer email="densepcr@example.org">densepcr developers</maintainer>
  <license>Apache-2.0</license>

  <!-- The node speaks DDS itself (RustDDS through ros2-client): no rclrs, no message packages
       to build against. These are what it talks to at run time. -->
  <exec_depend>sensor_msgs</exec_depend>
  <exec_depend>vision_msgs</exec_depend>
  <exec_depend>diagnostic_msgs</exec_depend>
  <exec_depend>launch_ros</exec_depend>

  <export>
    <build_type>ament_cargo</build_type>
  </export>
</package>
