"""The ``compare`` subcommands, one module each: ``HELP`` (the one-line help),
``add_arguments(parser)`` and ``run(args) -> int``. :mod:`compare.cli` builds the parser
from them and maps the errors to exit status 2."""
