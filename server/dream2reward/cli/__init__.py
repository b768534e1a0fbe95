"""Command-line entry points (`d2r`)."""
