"""`python -m lsm_ocp` runs the command-line tool.

Its first statement makes SIGINT and SIGTERM end the process with one line and exit code
130 (143), so that a signal during the imports that follow shows no traceback; `cli.main`
then installs the handling of the command's work (`interrupts.raise_on_signals`).
"""

from .interrupts import exit_at_once

exit_at_once()

import sys  # noqa: E402

from .cli import main  # noqa: E402

sys.exit(main())
