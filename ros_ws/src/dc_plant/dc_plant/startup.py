"""
What the plant's first step waits for in its peers' own reports (pure logic).

The plant sees only its own endpoints matched. A writer delivers a volatile sample only to
the readers it has matched, and a reader takes it only from a writer it has matched; each
side matches on its own schedule (Fast DDS repairs a lost discovery message on a heartbeat,
seconds later on a loaded machine). So whether the designer's readers matched the plant's
and the controller's writers, and whether the controller's writer matched every reader of
``/dc/input``, only those nodes know. They report the counts in their diagnostics
(:data:`dc_common.contract.DESIGNER_DIAGNOSTICS` and ``CONTROLLER_DIAGNOSTICS``, published
at once on a match), and the plant holds ``x_0`` until the reports show every pair matched.
"""


def reported_count(values, key):
    """
    Return the count ``values[key]`` of a diagnostics report.

    Parameters
    ----------
    values : dict or None
        The report's key-value pairs (strings), None when no report arrived.
    key : str
        The key of a matched count.

    Returns
    -------
    int or None
        The count, or None when there is no report, no such key, or not a count.

    """
    if values is None:
        return None
    try:
        count = int(values[key])
    except (KeyError, TypeError, ValueError):
        return None
    return count if count >= 0 else None


# The counts each role reports, and which listed endpoints each must reach.
REPORTED_MATCHES = {
    'designer': (('matched_state_publishers', 'state_writers'),
                 ('matched_input_publishers', 'input_writers')),
    'controller': (('matched_state_publishers', 'state_writers'),
                   ('matched_input_subscriptions', 'input_readers')),
}


def unreported_matches(peers, state_writers, input_writers, input_readers):
    """
    Return what the peers' reports do not show matched yet (empty: nothing).

    Parameters
    ----------
    peers : list of (str, str, dict or None)
        ``(node name, role, latest report)`` of each peer waited for, role ``designer`` or
        ``controller`` (:data:`REPORTED_MATCHES`); the report is None before one arrived.
    state_writers, input_writers : int
        Writers of ``/dc/state`` and ``/dc/input`` listed in the graph that a reliable reader
        can match: the peers' readers must have matched each of them.
    input_readers : int
        Readers of ``/dc/input`` listed in the graph that the controller's reliable,
        volatile writer can match (the plant's own included).

    Returns
    -------
    list of str
        One sentence per count still short, naming the node, the key and the count wanted.

    """
    listed = {'state_writers': state_writers, 'input_writers': input_writers,
              'input_readers': input_readers}
    missing = []
    for name, role, report in peers:
        for key, endpoints in REPORTED_MATCHES[role]:
            wanted = max(listed[endpoints], 1)
            reported = reported_count(report, key)
            if reported is None or reported < wanted:
                missing.append('%s to report %s >= %d on /diagnostics (%s)'
                               % (name, key, wanted, 'no report yet' if report is None
                                  else 'reported %s' % report.get(key, 'nothing')))
    return missing
