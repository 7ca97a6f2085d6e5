"""Subcommands of the ``wastedepth`` CLI, discovered by :mod:`wastedepth.cli` (one module each)."""
