"""Exceptions of the aeroelastic_twin core.

Each subclasses the builtin a caller would catch anyway, so ``except ValueError``
keeps working; the subclass says which part of the twin refused.
"""
from __future__ import annotations


class ParameterError(ValueError):
    """A rig, effect or configuration value is missing, malformed or unphysical."""


class ConfigFileError(ParameterError):
    """A configuration file cannot be read or parsed (bad YAML, wrong layout)."""


class SolverError(RuntimeError):
    """A numerical solve (root bracket, integration, Newton, continuation) failed."""


class NoFlutterError(SolverError):
    """No flutter crossing exists in the speed range searched."""


class DataError(ValueError):
    """Measured or recorded data is unusable (NaN, out of order, missing topic, ...)."""


class BagError(DataError):
    """A rosbag2 folder is missing, truncated, foreign or lacks needed topics."""


class UsageError(ParameterError):
    """A command-line argument is malformed or out of range (the CLI exits with code 2)."""
