"""Scenarios and the sampled loop, without ROS: the parameter table, scenario files, simulate,
metrics.

``parameters`` declares every parameter once (nodes and offline loader share it); ``scenario``
reads a ROS 2 parameter file into core objects; ``simulation`` is the sampled loop the nodes
run step for step; ``metrics`` the figures of merit of any run.
"""
