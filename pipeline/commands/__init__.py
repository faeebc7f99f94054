"""Subcommands of the silmocap command line, one module each."""
