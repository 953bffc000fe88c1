"""A recorded session as data: signals and segments, offline analysis of a session and
import of lab recordings (docs/bags.md).

Imports numpy, scipy, yaml and the core subpackages below it (physics, nonlinear,
estimation); reading and writing bags is `bags/`.
"""
