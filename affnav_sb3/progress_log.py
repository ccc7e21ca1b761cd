"""Log lines with the time left, for long loops whose progress bar nobody sees.

A tqdm bar needs a terminal: in a log file or a CI job it is hidden (``--no-progress``) or a
stream of carriage returns. :class:`ProgressLog` then logs one line per epoch or stage, with an
estimate of the time left from the mean time of the steps so far.
"""

from __future__ import annotations

import logging
import sys
import time


def stderr_is_terminal() -> bool:
    """Whether a progress bar on stderr can be seen."""
    try:
        return sys.stderr.isatty()
    except (AttributeError, ValueError):  # replaced or closed stderr
        return False


def duration(seconds: float) -> str:
    """``"42 s"``, ``"3.5 min"`` or ``"1.2 h"``."""
    if seconds < 90:
        return f"{seconds:.0f} s"
    if seconds < 5400:
        return f"{seconds / 60:.1f} min"
    return f"{seconds / 3600:.1f} h"


class ProgressLog:
    """One ``logging`` line per finished step of ``total``, with the time left.

    :param what: what is being done, such as ``"manipulation classifier"``.
    :param total: the number of steps (epochs, scenes).
    :param logger: where the lines go (level INFO).
    :param unit: the step's name in the line.
    :param done: steps finished before (a resumed run); not counted in the rate.
    :param enabled: log at all; by default only when stderr is not a terminal.
    """

    def __init__(
        self,
        what: str,
        total: int,
        logger: logging.Logger,
        unit: str = "epoch",
        done: int = 0,
        enabled: bool | None = None,
    ) -> None:
        self.what, self.total, self.log, self.unit = what, int(total), logger, unit
        self.done = self._start_done = int(done)
        self.enabled = (not stderr_is_terminal()) if enabled is None else enabled
        self.t0 = time.monotonic()

    def step(self, detail: str = "", n: int = 1) -> None:
        """Count ``n`` finished steps and log a line.

        :param detail: appended to the line (a loss, a scene name).
        """
        self.done += n
        if not self.enabled:
            return
        elapsed = time.monotonic() - self.t0
        rate = elapsed / max(self.done - self._start_done, 1)
        left = rate * max(self.total - self.done, 0)
        extra = f"; {detail}" if detail else ""
        self.log.info(
            "%s: %s %d/%d done in %s, about %s left%s",
            self.what,
            self.unit,
            self.done,
            self.total,
            duration(elapsed),
            duration(left),
            extra,
        )
