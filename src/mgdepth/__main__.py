"""`python -m mgdepth` runs the command line."""

import sys

from mgdepth.cli import main

sys.exit(main())
