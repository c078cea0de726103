"""Action modules of the command line: thin orchestration over the algorithm modules.

Each has ``register(subparsers)`` and ``run(args) -> int`` (see :mod:`..cli`).
"""
