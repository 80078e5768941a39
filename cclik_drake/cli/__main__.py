"""Allow ``python -m cclik_drake.cli``."""

from cclik_drake.cli import run_console

run_console()
