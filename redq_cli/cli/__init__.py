"""The `redq` command line: parse, validate, call one function per command. No maths here, no torch at import.

cli/app.py holds the Typer app, the root options, the error guard and
`main(argv)` (which the console script, redq_cli/__main__.py, calls); each command group has
its module, imported here so that its commands are registered on `app`:
train.py (train, resume), policy.py (eval, render, watch), runs.py (ls, plot),
sweep.py and bench.py. The RunConfig options of train, resume, sweep and
bench are generated from the field declarations by typer_parameters.py.
"""

from __future__ import annotations

import sys

# Each registers its commands; `redq --help` lists them in this order.
from redq_cli.cli import (
    bench,  # noqa: F401,E402
    policy,  # noqa: F401,E402  eval, render, watch
    records_commands,  # noqa: F401,E402  records save, restore, progress
    runs,  # noqa: F401,E402  plot, ls
    sweep,  # noqa: F401,E402
    train,  # noqa: F401,E402  train, resume
)
from redq_cli.cli.app import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, app, main

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_USAGE", "app", "main"]

if __name__ == "__main__":
    sys.exit(main())
