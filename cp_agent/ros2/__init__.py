"""ROS 2 vehicles on the bus without ROS: CDR over Zenoh (rmw_zenoh or zenoh-bridge-ros2dds)."""
