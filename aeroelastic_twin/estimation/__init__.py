"""Estimation from measured response: modal identification, flutter prediction, LCO
prediction, model updating and the online estimator (docs/estimation.md).

Imports numpy, scipy, `physics` and `nonlinear` only; the ROS shell is `nodes/estimator.py`.
"""
