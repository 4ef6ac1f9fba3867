"""What the first step waits for in the peers' reports (dc_plant.startup)."""

from dc_plant.startup import reported_count, unreported_matches
import pytest


def report(**counts):
    return {key: str(value) for key, value in counts.items()}


@pytest.mark.parametrize('values, expected', [
    (None, None), ({}, None), ({'k': 'x'}, None), ({'k': '-1'}, None), ({'k': '2.5'}, None),
    ({'k': '0'}, 0), ({'k': '3'}, 3)])
def test_reported_count_reads_only_a_count(values, expected):
    assert reported_count(values, 'k') == expected


def test_nothing_is_waited_for_without_peers():
    assert unreported_matches([], 1, 1, 2) == []


def test_the_designer_waits_for_both_readers_matched_to_every_listed_writer():
    designer = report(matched_state_publishers=1, matched_input_publishers=1)
    assert unreported_matches([('dc_designer', 'designer', designer)], 1, 1, 3) == []
    # A second /dc/input writer (a test probe) listed: the designer has not matched it yet.
    missing = unreported_matches([('dc_designer', 'designer', designer)], 1, 2, 3)
    assert missing == ['dc_designer to report matched_input_publishers >= 2 on /diagnostics '
                       '(reported 1)']


def test_no_report_and_an_old_report_are_both_waited_for():
    missing = unreported_matches([('dc_designer', 'designer', None)], 1, 1, 2)
    assert len(missing) == 2 and all('no report yet' in item for item in missing)
    old = unreported_matches([('dc_designer', 'designer', {'samples': '0'})], 1, 1, 2)
    assert len(old) == 2 and all('reported nothing' in item for item in old)


def test_the_controller_writer_must_reach_every_listed_reader():
    controller = report(matched_state_publishers=1, matched_input_subscriptions=2)
    peers = [('dc_controller', 'controller', controller)]
    assert unreported_matches(peers, 1, 1, 2) == []
    assert unreported_matches(peers, 1, 1, 3) == [
        'dc_controller to report matched_input_subscriptions >= 3 on /diagnostics '
        '(reported 2)']


def test_a_count_of_zero_listed_endpoints_still_wants_one_match():
    # The graph can lag the report: at least the one writer the loop needs must be matched.
    controller = report(matched_state_publishers=0, matched_input_subscriptions=0)
    assert len(unreported_matches([('c', 'controller', controller)], 0, 0, 0)) == 2
