"""`python -m lsm_ocp` runs the command-line tool."""

import sys

from .cli import main

sys.exit(main())
