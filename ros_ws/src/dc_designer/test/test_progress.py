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


def test_off_a_terminal_a_tool_can_ask_for_a_line_per_update():
    stream = io.StringIO()
    progress = Progress(5, unit='blocks', stream=stream, lines='iterate')
    progress.update(2)
    progress.update(3)
    lines = stream.getvalue().splitlines()
    assert [line.split(' (')[0] for line in lines] == ['iterate: 2/5 blocks',
                                                       'iterate: 5/5 blocks']
    assert all(line.endswith(' s)') for line in lines)
    # Quiet asked for, or a terminal (the bar instead): no lines.
    quiet = io.StringIO()
    Progress(5, unit='blocks', stream=quiet, enabled=False, lines='iterate').update(5)
    assert quiet.getvalue() == ''
    terminal = Terminal()
    Progress(5, unit='blocks', stream=terminal, lines='iterate').update(5)
    assert 'iterate: ' not in terminal.getvalue() and '5/5' in terminal.getvalue()
