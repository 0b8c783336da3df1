"""One module per command-line verb: ``register(subparsers)`` and ``run(args)``."""
