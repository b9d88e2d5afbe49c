"""The ``mela`` command line (typer): :mod:`~melacli.cli.app` holds the app.

May import every other part of melacli, but only inside command functions (torch and MuJoCo
are imported lazily, so ``mela --help`` stays instant). Nothing outside ``melacli.cli``
imports it.
"""
