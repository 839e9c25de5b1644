"""Starts the densepcr node with a params file and the usual camera remaps.

    ros2 launch densepcr densepcr.launch.py image:=/camera/color/image_raw \\
        camera_info:=/camera/color/camera_info params_file:=/path/to/densepcr.yaml

Every argument has a default; `ros2 launch densepcr densepcr.launch.py --show-args` lists them.
"""

from launch import LaunchDescription
from launch.actions import DeclareLaunchArgument
from launch.substitutions import LaunchConfiguration, PathJoinSubstitution
from launch_ros.actions import Node
from launch_ros.substitutions import FindPackageShare

# (argument, default, what it is): topic arguments remap the node's relative topic names.
ARGUMENTS = [
    ("params_file", PathJoinSubstitution([FindPackageShare("densepcr"), "config", "densepcr.yaml"]),
     "the node's parameters (ROS 2 params file)"),
    ("namespace", "", "namespace of the node and its topics"),
    ("image", "/camera/image_raw", "sensor_msgs/Image input"),
    ("camera_info", "/camera/camera_info", "sensor_msgs/CameraInfo (cloud_frame:=camera)"),
    ("depth", "/camera/aligned_depth_to_color/image_raw", "aligned depth image (cloud_frame:=camera)"),
    ("detections", "/detections", "vision_msgs/Detection2DArray (input:=detections)"),
]


def generate_launch_description():
    remapped = ["image", "camera_info", "depth", "detections"]
    return LaunchDescription(
        [DeclareLaunchArgument(name, default_value=default, description=text)
         for name, default, text in ARGUMENTS]
        + [
            Node(
                package="densepcr",
                executable="densepcr",
                name="densepcr",
                namespace=LaunchConfiguration("namespace"),
                # The binary's subcommand; launch_ros appends --ros-args with the rest.
                arguments=["node"],
                parameters=[LaunchConfiguration("params_file")],
                remappings=[(t, LaunchConfiguration(t)) for t in remapped],
                output="screen",
            )
        ]
    )
