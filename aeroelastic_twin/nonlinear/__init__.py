"""Nonlinear response: time integration, LCO characterisation, the Hopf normal form,
LCO branches by continuation and up/down speed sweeps (docs/nonlinear.md).

Imports numpy, scipy and `physics` (downward only); no plotting, no ROS.
"""
