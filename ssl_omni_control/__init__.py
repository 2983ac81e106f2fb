"""
Model and control of an omnidirectional RoboCup Small Size League robot.

The model follows the ITAndroids Small Size dynamics report (equation numbers in the
docstrings are the report's); see ``MODEL_NOTES.md`` for its errata.
"""
