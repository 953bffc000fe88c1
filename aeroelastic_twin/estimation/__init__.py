"""Estimation from measured response: modal identification, flutter prediction and its
fusion, LCO prediction, model updating and the online estimator (docs/estimation.md).

Imports numpy, scipy, `physics`, `nonlinear` and the top-level helpers (errors,
progress, interface) only; the ROS shell is `nodes/estimator.py`.
"""
