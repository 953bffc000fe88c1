"""Nonlinear response: time integration, LCO characterisation, the Hopf normal form,
LCO branches by continuation and up/down speed sweeps (docs/nonlinear.md).

Imports numpy, scipy, `physics` and the top-level helpers (errors, progress) only:
downward, no plotting, no ROS. numba compiles the integrator kernel; it is imported on
the first integration, not with this package, and the kernel runs as plain Python
without it (docs/architecture.md).
"""
