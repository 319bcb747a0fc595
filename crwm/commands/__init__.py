"""Subcommands of the `crwm` command line, one module each."""
