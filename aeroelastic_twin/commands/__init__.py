"""Subcommands of ``aeroelastic-twin``: one module each, each with ``register(subparsers)``."""
