"""The ``mela`` command line (typer).

Inside: :mod:`~melacli.cli.app` (the typer app, ``--version``, registration; the ``mela``
entry point is ``melacli.cli.app:app``, and ``python -m melacli.cli`` runs it too), one module
per command group (:mod:`~melacli.cli.presets`, :mod:`~melacli.cli.env`,
:mod:`~melacli.cli.train`, :mod:`~melacli.cli.eval`, :mod:`~melacli.cli.analysis` with
``export``, :mod:`~melacli.cli.bench`), :mod:`~melacli.cli.support` (the MelaError-to-exit
decorator and shared options), :mod:`~melacli.cli.console` (rich output) and
:mod:`~melacli.cli.progress` (the live training panel).

May import every other part of melacli, but only inside command functions (torch and MuJoCo
are imported lazily, so ``mela --help`` stays instant). Nothing outside ``melacli.cli``
imports it.
"""
