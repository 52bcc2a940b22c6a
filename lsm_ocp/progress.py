"""Progress of long work on stderr: the one writer of every command's progress lines.

Rules: progress goes to stderr only (stdout holds the result, `--json` included). A
stage ("design: solving (IPOPT) ...") is a line of its own. A running count is one line
rewritten in place on a terminal; elsewhere (a log, a pipe) it is written only where the
caller says it is due, e.g. every tenth of the work and at its end (`Meter.count`), so a
log gets a few lines, not one per step. `Meter(False)` writes nothing. Every public
function whose work can run long takes `progress` (True, the default, as `trace_family`:
lines on stderr; False: none).
"""

from __future__ import annotations

import sys

__all__ = ["Meter"]


class Meter:
    """Progress lines of one piece of work on stderr; `enabled` False writes nothing."""

    def __init__(self, enabled: bool = True):
        self.enabled = bool(enabled)
        self.stream = sys.stderr
        self.tty = self.enabled and self.stream.isatty()
        self.open = False  # a rewritten line is on the terminal, without its newline

    def stage(self, text: str) -> None:
        """`text` as a line of its own (what the work does now)."""
        if self.enabled:
            self.stream.write(("\r\x1b[K" if self.open else "") + text + "\n")
            self.open = False
            self.stream.flush()

    def running(self, text: str, due: bool = True) -> None:
        """`text` as the running line: rewritten on a terminal, else written if `due`."""
        if not self.enabled:
            return
        if self.tty:
            self.stream.write("\r\x1b[K" + text)
            self.open = True
        elif due:
            self.stream.write(text + "\n")
        self.stream.flush()

    def count(self, done: int, total: int, text: str, parts: int = 10) -> None:
        """The running line "`text` done/total", due every `parts`-th of `total` and at
        its end."""
        every = max(1, total // parts)
        self.running(f"{text} {done}/{total}", due=done % every == 0 or done == total)

    def close(self) -> None:
        """End a rewritten line with its newline."""
        if self.open:
            self.stream.write("\n")
            self.stream.flush()
            self.open = False
