"""What the controller computes, without ROS: tracking laws, disturbance estimators,
identification.

``laws`` holds the paper's force-balance estimator and control laws (eqs. 6, 9-11) and the
baselines; ``estimators`` the estimators that close its one-sample lag; ``identification`` the
least-squares fit of the friction parameters. Imports only :mod:`friction_control.physics`.
"""
