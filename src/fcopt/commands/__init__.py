"""CLI commands, one module each, each with ``register(app)``; discovered by :mod:`fcopt.cli`."""
