"""One module per ``harvest`` subcommand; each has ``register(subparsers)``. Modules without it hold
parts of a subcommand (``calibrate_collect``, ``calibrate_solve``) or what several share (``common``)."""
