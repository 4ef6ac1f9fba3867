#!/usr/bin/env python3
"""
Per-file test durations of the last ``make test`` (or ``make check``), from its JUnit files.

``colcon test`` writes ``ros_ws/build/<package>/pytest.xml`` and ``make test`` writes the
system tests' ``ros_ws/build/system_tests.xml``. A test case's time there is its setup, call
and teardown, so a file's total is what it costs one pytest-xdist worker (its fixtures
included). Prints a table, largest first, with each suite's sum::

    python tools/test_durations.py            # every file
    python tools/test_durations.py --top 15   # the 15 largest
    python tools/test_durations.py --json docs/results/data/test_durations.json --label L

``--json`` also records each suite's wall time (its JUnit ``testsuite`` time: the pytest
session, workers included) and the JUnit timestamp, under ``label``.
"""

import argparse
import collections
import glob
import json
import os
import sys
import xml.etree.ElementTree as ElementTree

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SYSTEM_JUNIT = os.path.join('ros_ws', 'build', 'system_tests.xml')


def junit_files(root):
    """Return ``{suite: path}``: each package's pytest.xml and the system tests' file."""
    files = {os.path.basename(os.path.dirname(path)): path for path in
             sorted(glob.glob(os.path.join(root, 'ros_ws', 'build', '*', 'pytest.xml')))}
    system = os.path.join(root, SYSTEM_JUNIT)
    if os.path.exists(system):
        files['system tests'] = system
    return files


def file_durations(path):
    """Return ``{test file: (seconds, test cases)}`` of one JUnit file."""
    totals = collections.defaultdict(lambda: [0.0, 0])
    for case in ElementTree.parse(path).getroot().iter('testcase'):
        # classname is the dotted module path (then the class, if any): the test file is
        # the last part that starts with test_.
        parts = case.get('classname', '').split('.')
        names = [part for part in parts if part.startswith('test_')]
        name = names[0] + '.py' if names else case.get('classname', '?')
        totals[name][0] += float(case.get('time', 0.0))
        totals[name][1] += 1
    return {name: tuple(value) for name, value in totals.items()}


def suite_wall_time(path):
    """Return ``(seconds, timestamp)`` of the pytest session a JUnit file records."""
    root = ElementTree.parse(path).getroot()
    suite = root if root.tag == 'testsuite' else root.find('testsuite')
    return float(suite.get('time', 0.0)), suite.get('timestamp', '')


def main(argv=None):
    parser = argparse.ArgumentParser(description=__doc__.split('\n\n')[0])
    parser.add_argument('--top', type=int, default=0, help='only the N largest files')
    parser.add_argument('--root', default=ROOT, help='the repository (default: this one)')
    parser.add_argument('--json', help='also write the figures to this JSON file')
    parser.add_argument('--label', default='', help='what run this was (with --json)')
    args = parser.parse_args(argv)
    files = junit_files(args.root)
    if not files:
        print('test_durations: no JUnit files under %s; run make test first'
              % os.path.join(args.root, 'ros_ws', 'build'), file=sys.stderr)
        return 1
    rows, sums = [], []
    for suite, path in files.items():
        durations = file_durations(path)
        sums.append((suite, sum(seconds for seconds, _ in durations.values()),
                     sum(count for _, count in durations.values())))
        rows += [(seconds, count, suite, name) for name, (seconds, count) in durations.items()]
    rows.sort(reverse=True)
    print('| file | suite | tests | seconds |')
    print('|---|---|---:|---:|')
    for seconds, count, suite, name in rows[:args.top or None]:
        print('| %s | %s | %d | %.1f |' % (name, suite, count, seconds))
    print()
    print('| suite | tests | seconds (one worker) |')
    print('|---|---:|---:|')
    for suite, seconds, count in sums:
        print('| %s | %d | %.1f |' % (suite, count, seconds))
    print('| all | %d | %.1f |' % (sum(c for _, _, c in sums), sum(s for _, s, _ in sums)))
    if args.json:
        suites = {}
        for suite, seconds, count in sums:
            wall_s, timestamp = suite_wall_time(files[suite])
            suites[suite] = {'tests': count, 'seconds_one_worker': round(seconds, 1),
                             'wall_s': round(wall_s, 1), 'timestamp': timestamp}
        record = {'label': args.label, 'suites': suites,
                  'files': [{'file': name, 'suite': suite, 'tests': count,
                             'seconds': round(seconds, 1)}
                            for seconds, count, suite, name in rows]}
        with open(args.json, 'w') as handle:
            json.dump(record, handle, indent=1)
            handle.write('\n')
    return 0


if __name__ == '__main__':
    sys.exit(main())
