"""Sub-commands of ``omniservo``: each module here that defines ``register(subparsers)`` is one command.

``register`` adds its parser to the argparse sub-parsers and sets ``func`` (taking the parsed
arguments and returning the exit code) with ``parser.set_defaults(func=...)``. Modules should import
heavy dependencies inside ``func`` so that ``omniservo --help`` stays fast.
"""
