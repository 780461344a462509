"""The ROS 2 nodes: thin wiring of the core to topics, parameters, time and the OS.

The only layer (with the commands and test support above it) that imports rclpy.
"""
