"""Test support: the launch-free in-process harness and the fault-injection kit.

Nothing in the product imports this package; tests and ``bench`` studies do.
"""
