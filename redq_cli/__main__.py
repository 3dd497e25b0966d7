"""`python -m redq_cli` and the `redq` console script: start the CLI, Ctrl-C during start-up
included.

Importing the CLI (typer, rich, the command modules) takes a noticeable moment; a Ctrl-C in it
ends as every other interruption does (one line, exit 130), not as a KeyboardInterrupt traceback.
"""

import sys


def run() -> None:
    try:
        from redq_cli.cli import main
    except KeyboardInterrupt:
        print("interrupted", file=sys.stderr)
        sys.exit(130)
    sys.exit(main())


if __name__ == "__main__":
    run()
