"""CLI subcommands: each module here defines ``register(subparsers)``.

``app.cli`` discovers the modules of this package, so a subsystem adds a
subcommand by adding one module, without editing a central list.  ``register``
adds a parser whose ``func`` default takes the parsed ``argparse.Namespace``
and returns an exit code.
"""
