"""``python -m gpcd``."""

from gpcd.cli import run

run()
