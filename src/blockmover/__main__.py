"""`python -m blockmover ...`: the same commands as the `blockmover` script."""

from blockmover.cli import app

if __name__ == "__main__":
    app(prog_name="blockmover")
