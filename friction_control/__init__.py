"""Motion stage with friction, controlled by an on-line force-balance friction estimator.

The package's core (``friction``, ``forces``, ``plant``, ``encoder``, ``reference``, ``control``,
``scenario``, ``simulation``, ``metrics``) imports without ROS; ``friction_control.nodes``
wires it to ROS 2 topics, parameters and time.
"""
__version__ = '0.1.0'
