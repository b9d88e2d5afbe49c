"""``python -m melacli.cli``: the same as the ``mela`` command."""

from melacli.cli.app import app

app()
