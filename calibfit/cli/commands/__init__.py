"""One module per command-line verb.

Each defines ``HELP`` (its one-line summary, all that ``calibfit --help``
needs), ``register(subparsers)`` (adds the verb's parser with every option,
generated from the option table by :mod:`calibfit.cli.options` where the verb
has an option class) and ``run(args)`` (does the work, importing numerical
code only there). A verb module's top level imports nothing heavy:
``calibfit --help`` imports them all.
"""
