"""One module per command-line verb.

Each defines ``HELP`` (its one-line summary, all that ``calibfit --help``
needs), ``register(subparsers)`` (adds the verb's parser with every option)
and ``run(args)`` (does the work, importing numerical code only there).
"""
