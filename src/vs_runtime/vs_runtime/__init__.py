"""The runtime nodes import: rclpy, or the ROS-2-compatible Cyclone DDS runtime (embedded/); message classes; ROS 2 arguments."""
