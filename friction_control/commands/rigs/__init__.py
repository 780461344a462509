"""Processes that ``bench`` and the fault tests start: bare DDS rings and the pipeline rig."""
