"""One module per ``uam`` subcommand (see uam/cli.py)."""
