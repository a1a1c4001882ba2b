"""`python -m blockmover ...`: the same commands as the `blockmover` script."""

from blockmover.cli import app

app(prog_name="blockmover")
