"""The stage and its world, without ROS: friction, external forces, the plant, its sensors, y(t).

Lowest layer: imports only numpy and the standard library. Everything above it (the control
laws, the sampled loop, the nodes) takes its physics from here.
"""
