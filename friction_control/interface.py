"""The package's ROS interface as plain names: topics, the joint, named-value fields.

Strings only and no rclpy, so the nodes that publish these topics and the recording layer
that reads them back share one definition.
"""
from __future__ import annotations

JOINT = 'stage'
"""The one joint of the stage, in every JointState and JointTrajectory."""

ENCODER_TOPIC = '/encoder'
COMMAND_TOPIC = '/force_command'
REFERENCE_TOPIC = '/reference'
GROUND_TRUTH_TOPIC = '/plant/ground_truth'
CONTROLLER_STATE_TOPIC = '/controller/state'
CLOCK_TOPIC = '/clock'
DIAGNOSTICS_TOPIC = '/diagnostics'

RECORDED_TOPICS = (ENCODER_TOPIC, COMMAND_TOPIC, REFERENCE_TOPIC, GROUND_TRUTH_TOPIC,
                   CONTROLLER_STATE_TOPIC, CLOCK_TOPIC)
"""The topics a run's metrics and figures are made from, as recorded."""
RECORDING_DEPTH = 100_000
"""Queue depth of every recording reader of :data:`RECORDED_TOPICS` (the reasons:
``friction_control/nodes/qos.py``)."""

GROUND_TRUTH_NAMES = ('x', 'v', 'friction', 'tau1', 'psi', 'applied_force', 'psi_mean',
                      'stuck_time')
"""Quantities of ``/plant/ground_truth``, in ``name`` with their values in ``position``."""
MEMORY_NAMES = ('z',)
"""What ``/plant/ground_truth`` carries after :data:`GROUND_TRUTH_NAMES` for a plant whose
friction has a state (LuGre, ``friction_dynamics: lugre``): the bristle deflection z (m)."""
CONTROLLER_STATE_NAMES = ('psi_hat', 'tracking_error', 'tau2', 'velocity',
                          'desired_acceleration', 'y')
"""Quantities of ``/controller/state``, in ``name`` with their values in ``position``."""

FIRST_SAMPLE_KEY = 'first_sample_stamp_ns'
"""Key of the plant's ``/diagnostics`` value holding the stamp of its sample 0 (time 0 of its
run, ns): a reference started while the plant runs continues the trajectory from it."""
