"""A recorded session as data: signals and segments, offline analysis of a session,
import of lab recordings and their data quality (docs/bags.md).

Imports numpy, scipy, yaml, the core subpackages below it (physics, nonlinear, rig,
estimation) and the top-level helpers; reading and writing bags is `bags/`.
"""
