"""
Text progress bar for the long offline runs (``reproduce``, ``iterate``).

On a terminal the line is redrawn in place; otherwise a line is written about every 10 %
so logs stay short. The time left is extrapolated from the rate so far.
"""

import sys
import time


class Progress:
    """
    Progress of ``total`` units of work (trials, blocks) on ``stream`` (stderr).

    Parameters
    ----------
    total : int
        Units to do.
    unit : str
        Their name in the line (``'trials'``, ``'blocks'``).
    stream : file, optional
        Where to write, default ``sys.stderr``.
    enabled : bool
        ``False`` writes nothing.
    width : int
        Characters of the bar.
    note : str, optional
        Appended to the time-left estimate (e.g. why it may run low).

    """

    def __init__(self, total, unit='trials', stream=None, enabled=True, width=20, note=''):
        self.total = total
        self.unit = unit
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.enabled = enabled
        self.width = width
        self.note = note
        self.started = time.perf_counter()
        self.interactive = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self._last_decile = -1

    def line(self):
        """Return the current progress line."""
        elapsed = time.perf_counter() - self.started
        filled = int(self.width * self.done / self.total) if self.total else self.width
        text = '[%s%s] %d/%d %s, %.0f s elapsed' % (
            '#' * filled, '.' * (self.width - filled), self.done, self.total, self.unit,
            elapsed)
        if 0 < self.done < self.total:
            text += ', ~%.0f s left%s' % (elapsed / self.done * (self.total - self.done),
                                          self.note)
        return text

    def update(self, count):
        """Record ``count`` more finished units and redraw."""
        self.done += count
        if not self.enabled:
            return
        if self.interactive:
            self.stream.write('\r' + self.line())
            if self.done >= self.total:
                self.stream.write('\n')
        else:
            decile = 10 * self.done // max(1, self.total)
            if decile != self._last_decile:
                self._last_decile = decile
                self.stream.write(self.line() + '\n')
        self.stream.flush()
