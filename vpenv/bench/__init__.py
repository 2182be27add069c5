"""Benchmarks that print figures (``python -m vpenv.bench NAME``); never timed tests.

Each module here defines ``NAME``, ``HELP``, ``add_arguments(parser)`` and ``run(args) -> int``.
"""
