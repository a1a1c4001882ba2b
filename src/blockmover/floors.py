"""Moved to `blockmover.experiments.floors` (the harness around the core); this name stays importable
and is that module itself, so its functions, and a test's monkeypatching of them, are shared."""

import sys

import blockmover.experiments.floors as _moved

sys.modules[__name__] = _moved
