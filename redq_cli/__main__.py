import sys

from redq_cli.cli import main

sys.exit(main())
