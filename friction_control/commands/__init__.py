"""The ``python -m friction_control <command>`` commands and the benchmark rigs they use.

``cli`` dispatches; each command is a module with ``configure_parser`` and ``execute``.
``rigs`` holds the bare DDS processes (ping-pong, bare loop) and the process rig that start
what ``bench`` measures the pipeline against.
"""
