"""The `redq` command line: parse, validate, call one function per command. No maths, no torch at
import. app.py holds the app, the error guard and `main(argv)`; each command module imported here
registers its commands; the hyperparameters' flags are cli/flags.py's."""

from __future__ import annotations

import sys

# Each registers its commands; `redq --help` lists them in this order.
from redq_cli.cli import (
    bench_command,  # noqa: F401,E402
    policy_commands,  # noqa: F401,E402  eval, render, watch
    records_commands,  # noqa: F401,E402  records save, restore, progress
    runs,  # noqa: F401,E402  plot, ls
    sweep,  # noqa: F401,E402
    train,  # noqa: F401,E402  train, resume
)
from redq_cli.cli.app import EXIT_FAILURE, EXIT_INTERRUPTED, EXIT_USAGE, app, main

__all__ = ["EXIT_FAILURE", "EXIT_INTERRUPTED", "EXIT_USAGE", "app", "main"]

if __name__ == "__main__":
    sys.exit(main())
