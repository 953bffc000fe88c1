"""Subcommands of ``aeroelastic-twin``: one module each, each with ``register(subparsers)``.

Argument parsing, calls into the subsystems and printing only; no library code lives
here. Imports numpy, scipy, yaml and any subpackage but ``nodes``; the edge libraries
(rosbags, rerun, matplotlib) load only inside a command that needs them, so ``--help``
stays fast and the CLI runs without ROS.
"""
