"""ROS 2 Nav2 base driver reached over zenoh (zenoh-bridge-ros2dds or rmw_zenoh): ``Nav2Base``."""
