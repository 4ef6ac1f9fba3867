"""
The progress bar of the long offline runs (``reproduce``, ``iterate``, ``affine``): tqdm.

Units done, rate and time left, redrawn in place on a terminal; quiet when the stream is not
a terminal (a log or a pipe gets no bar) or when the run asked for quiet (``--quiet``,
``--no-progress``). A tool that runs for long between units (``iterate``: a redesign) asks
for ``lines`` instead off a terminal: one plain line per update, so that a log shows signs of
life. The count is kept either way, so a caller can read :attr:`done`.
"""

import sys
import time

from tqdm import tqdm


class Progress:
    """
    Progress of ``total`` units of work (trials, blocks) on ``stream`` (stderr).

    Parameters
    ----------
    total : int
        Units to do.
    unit : str
        Their name (``'trials'``, ``'blocks'``).
    stream : file, optional
        Where to draw, default ``sys.stderr``.
    enabled : bool
        ``False`` draws nothing.
    width : int
        Characters of the bar itself.
    note : str, optional
        Shown after the bar (e.g. why the time left may run low).
    lines : str, optional
        Off a terminal, write ``'<lines>: done/total unit (elapsed s)'`` per update (the
        tool's name); ``None``: nothing off a terminal.

    """

    def __init__(self, total, unit='trials', stream=None, enabled=True, width=20, note='',
                 lines=None):
        self.total = total
        self.unit = unit
        self.done = 0
        self.stream = sys.stderr if stream is None else stream
        self.interactive = hasattr(self.stream, 'isatty') and self.stream.isatty()
        self.enabled = bool(enabled and self.interactive)
        self.lines = lines if enabled and not self.interactive else None
        self._started = time.perf_counter()
        self._bar = tqdm(total=total, unit=' ' + unit, file=self.stream,
                         disable=not self.enabled, ncols=None, leave=True,
                         bar_format='{l_bar}{bar:%d}{r_bar}' % width,
                         postfix=note.strip(' ,') or None)

    def update(self, count):
        """Record ``count`` more finished units and redraw (closing the bar at the end)."""
        self.done += count
        self._bar.update(count)
        if self.lines is not None and count:
            self.stream.write('%s: %d/%d %s (%.0f s)\n'
                              % (self.lines, self.done, self.total, self.unit,
                                 time.perf_counter() - self._started))
            self.stream.flush()
        if self.done >= self.total:
            self.close()

    def close(self):
        """End the bar (its last line stays)."""
        self._bar.close()
