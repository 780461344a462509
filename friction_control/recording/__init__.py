"""MCAP recordings, without ROS: the rosbag2-compatible writer, salvage, and reading runs back.

Imports no rclpy, so bags are written by the recorder node and checked, salvaged and reported
offline with the same code.
"""
