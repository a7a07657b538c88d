"""`python -m server.cli`: the `trep` command."""

import sys

from server.cli import main

sys.exit(main())
