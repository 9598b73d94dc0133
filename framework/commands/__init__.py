"""Subcommands of the ``suturekit`` command line: each module has ``add_parser(subparsers)``."""
