"""The simulated rig: sensors, tunnel speed schedule, turbulence and the rig simulator
that turns the model into sampled sensor data (docs/interfaces.md).

Imports numpy, scipy, `physics`, `nonlinear` and the top-level helpers only; the ROS
shell is `nodes/simulator.py`.
"""
