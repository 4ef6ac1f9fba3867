"""
The documents stay true to the code: the README, docs/interfaces.md and docs/results/.

* The README is for users: at most 8,000 characters, and every figure row of its results
  table links to a results page.
* Every relative link in the README and docs/ points to a file of the repository, and every
  dotted ``dc_*`` name in code, documents and tools imports.
* docs/interfaces.md names every topic, service, parameter and diagnostics key the code
  declares.
* Each results page gives the command behind its figures, the date and the machine, and the
  data files it quotes are committed beside it.
* Nothing cites a file outside the repository (``../shared``, ``DESIGN.md``).
"""

import glob
import importlib
import os
import re

from dc_common import contract
from dc_common.parameters import COMMON_PARAMETERS
from dc_controller.bridge import BRIDGE_PARAMETERS
from dc_controller.config import CONTROLLER_PARAMETERS
from dc_designer.node.settings import DESIGNER_PARAMETERS
from dc_plant.config import PLANT_PARAMETERS
import pytest

ROOT = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
README = os.path.join(ROOT, 'README.md')
INTERFACES = os.path.join(ROOT, 'docs', 'interfaces.md')
RESULTS = os.path.join(ROOT, 'docs', 'results')
README_LIMIT = 8000
DOTTED = re.compile(r'\b(dc_(?:common|plant|controller|designer)(?:\.[A-Za-z_]\w*)+)')
LINK = re.compile(r'\]\(([^)#\s]+)(?:#[^)]*)?\)')


def read(path):
    with open(path) as handle:
        return handle.read()


def documents():
    """Return the README and every Markdown file under docs/."""
    return [README] + sorted(glob.glob(os.path.join(ROOT, 'docs', '**', '*.md'),
                                       recursive=True))


def sources():
    """Return the package code, launch and config files, system tests and tools."""
    patterns = ['ros_ws/src/*/dc_*/**/*.py', 'ros_ws/src/*/launch/*.py',
                'ros_ws/src/*/config/*.yaml', 'tests/*.py', 'tools/*']
    return sorted({path for pattern in patterns
                   for path in glob.glob(os.path.join(ROOT, pattern), recursive=True)
                   if os.path.isfile(path)})


def resolves(dotted):
    """Tell whether ``a.b.c`` is an importable module or an attribute of one."""
    parts = dotted.split('.')
    for index in range(len(parts), 0, -1):
        try:
            obj = importlib.import_module('.'.join(parts[:index]))
        except ImportError:
            continue
        for attribute in parts[index:]:
            if not hasattr(obj, attribute):
                return False
            obj = getattr(obj, attribute)
        return True
    return False


def test_readme_is_short():
    text = read(README)
    assert len(text) <= README_LIMIT, '%d characters' % len(text)


def tables(text):
    """Return the Markdown tables of ``text`` as lists of body rows (no header, no rule)."""
    found, block = [], []
    for line in text.splitlines() + ['']:
        if line.startswith('|'):
            block.append(line)
        elif block:
            found.append([row for row in block[1:] if not set(row) <= set('|-: ')])
            block = []
    return found


def test_readme_results_table_links_every_row_to_a_results_page():
    linked = [table for table in tables(read(README))
              if any('docs/results/' in row for row in table)]
    assert len(linked) == 1, 'expected one table of headline results'
    assert len(linked[0]) >= 4
    for row in linked[0]:
        assert re.search(r'\]\(docs/results/\w+\.md(#[\w-]+)?\)', row), row


@pytest.mark.parametrize('path', documents(), ids=lambda p: os.path.relpath(p, ROOT))
def test_every_relative_link_points_into_the_repository(path):
    for target in LINK.findall(read(path)):
        if re.match(r'^[a-z]+://', target) or target.startswith('mailto:'):
            continue
        resolved = os.path.normpath(os.path.join(os.path.dirname(path), target))
        assert resolved.startswith(ROOT + os.sep), (path, target)
        assert os.path.exists(resolved), '%s links to %s, which does not exist' % (
            os.path.relpath(path, ROOT), target)


def test_every_dotted_name_imports():
    unresolved = []
    for path in sources() + documents():
        for number, line in enumerate(read(path).splitlines(), 1):
            for dotted in DOTTED.findall(line):
                if not dotted.endswith(('.py', '.md', '.json', '.yaml')) and \
                        not resolves(dotted):
                    unresolved.append('%s:%d: %s' % (os.path.relpath(path, ROOT), number,
                                                     dotted))
    assert unresolved == [], '\n'.join(unresolved)


def test_nothing_cites_a_file_outside_the_repository():
    cited = []
    package_tests = glob.glob(os.path.join(ROOT, 'ros_ws/src/*/test/*.py'))
    for path in sources() + documents() + package_tests:
        if os.path.samefile(path, __file__):
            continue  # this checker names what it looks for
        for number, line in enumerate(read(path).splitlines(), 1):
            if re.search(r'\.\./shared|DESIGN\.md', line):
                cited.append('%s:%d' % (os.path.relpath(path, ROOT), number))
    assert cited == []


def test_interfaces_names_every_topic_service_parameter_and_key():
    text = read(INTERFACES)
    names = [contract.STATE_TOPIC, contract.INPUT_TOPIC, contract.GAIN_TOPIC,
             contract.SUPERVISOR_TOPIC,
             contract.DIAGNOSTICS_TOPIC, contract.REDESIGN_SERVICE,
             contract.EXPORT_BAG_SERVICE, contract.APPROVE_SERVICE,
             contract.REJECT_SERVICE, contract.PROPOSAL_TOPIC, contract.PLANT_NODE,
             contract.CONTROLLER_NODE, contract.DESIGNER_NODE]
    for schema in (PLANT_PARAMETERS, CONTROLLER_PARAMETERS, DESIGNER_PARAMETERS,
                   COMMON_PARAMETERS, BRIDGE_PARAMETERS):
        names += [spec.name for spec in schema]
    names += list(contract.PLANT_DIAGNOSTICS + contract.CONTROLLER_DIAGNOSTICS
                  + contract.DESIGNER_DIAGNOSTICS + contract.BRIDGE_DIAGNOSTICS)
    names.append(contract.BRIDGE_NODE)
    missing = [name for name in names if '`%s`' % name not in text]
    assert missing == [], 'docs/interfaces.md does not name: %s' % missing


def results_pages():
    return sorted(glob.glob(os.path.join(RESULTS, '*.md')))


def test_there_are_results_pages():
    assert len(results_pages()) >= 5


@pytest.mark.parametrize('path', results_pages(), ids=os.path.basename)
def test_results_page_states_commands_date_and_machine(path):
    text = read(path)
    assert re.search(r'\b20\d\d-\d\d-\d\d\b', text), 'no date'
    assert re.search(r'(?i)machine', text), 'no machine'
    commands = re.findall(r'```(?:sh|bash)?\n(.*?)```', text, re.S)
    assert commands, 'no command block'
    for name in re.findall(r'data/([\w.-]+\.(?:json|txt))', text):
        assert os.path.isfile(os.path.join(RESULTS, 'data', name)), name
