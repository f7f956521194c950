"""One module per `rig` subcommand; each has `register(subparsers)` (see rig/cli.py)."""
