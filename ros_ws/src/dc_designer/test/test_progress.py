"""The tqdm progress bar: drawn on a terminal, quiet elsewhere, the count kept either way."""

import io

from dc_designer.experiments.progress import Progress


class Terminal(io.StringIO):
    """A stream that says it is a terminal."""

    def isatty(self):
        return True


def test_a_terminal_gets_units_rate_and_the_final_count():
    stream = Terminal()
    progress = Progress(10, unit='trials', stream=stream)
    for _ in range(10):
        progress.update(1)
    text = stream.getvalue()
    assert '10/10' in text and 'trials' in text and '100%' in text
    assert progress.done == 10


def test_a_log_or_a_quiet_run_gets_nothing_but_the_count_is_kept():
    for stream, enabled in ((io.StringIO(), True), (Terminal(), False)):
        progress = Progress(5, unit='blocks', stream=stream, enabled=enabled)
        progress.update(2)
        progress.update(3)
        assert stream.getvalue() == ''
        assert progress.done == progress.total == 5
