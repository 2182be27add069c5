"""Subcommands of the ``vpenv`` CLI (see :mod:`vpenv.cli`); one module per command."""
