"""``python -m tgm.cli``."""

from tgm.cli import app

app()
