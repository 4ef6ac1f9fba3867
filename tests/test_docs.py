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
* Every figure is true: each results page anchors its figures to the committed JSON they come
  from, and the README's headline figures are figures its linked pages anchor.

Figure anchors. An HTML comment right after a figure (invisible on the rendered page)::

    robust **69.6 %**<!-- fig data/reproduce_published.json stable_pct.robust %.1f -->
    DC 100 % at 8.19<!-- fig - an uncommitted run of 2026-12-10 -->

The figure is the last number before the comment on its line (after any earlier anchor).
``fig FILES EXPRESSION FORMAT``: ``FILES`` is a committed JSON relative to the page (several
joined by ``+``; ``^`` repeats the previous anchor's), ``EXPRESSION`` a Python expression over
it (its top-level keys are names, nested keys read as attributes or ``['key']``, each file's
name stem names its whole JSON, and ``len sum min max abs int median`` are there), and the figure
must read ``FORMAT % value`` (thousands commas aside). ``fig - WHY`` marks a figure with no
committed JSON behind it and says where it comes from (the paper, a stated setting, an
uncommitted run). A headline row of the README may round: each number of its figure column
must equal, to the digits it shows, a figure its linked page anchors (either kind), except a
number after ``target``, ``seed`` or ``block`` (a requirement or a name, not a measurement).
"""

import glob
import importlib
import json
import os
import re
import statistics
import tempfile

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


ANCHOR = re.compile(r'<!--\s*fig\s+(.*?)\s*-->')
NUMBER = re.compile(r'(?<![\w.>])[-+]?\d[\d,]*(?:\.\d+)?')
EXEMPT = re.compile(r'(?:target|seed|block)\s+$')
HELPERS = {'len': len, 'sum': sum, 'min': min, 'max': max, 'abs': abs, 'int': int,
           'median': statistics.median}


class Record(dict):
    """A JSON object whose keys also read as attributes."""

    def __getattr__(self, name):
        try:
            return self[name]
        except KeyError:
            raise AttributeError(name) from None


def load_record(path):
    with open(path) as handle:
        return json.load(handle, object_hook=Record)


def anchored_figures(path):
    """
    Return the page's anchors as ``(line, figure, spec)``: the figure's text, the anchor's.

    ``figure`` is ``None`` when no number precedes the anchor on its line.
    """
    found = []
    for number, line in enumerate(read(path).splitlines(), 1):
        start = 0
        for match in ANCHOR.finditer(line):
            numbers = NUMBER.findall(line, start, match.start())
            found.append((number, numbers[-1] if numbers else None, match.group(1)))
            start = match.end()
    return found


def figure_errors(path):
    """Return what is wrong with the anchored figures of the page at ``path``."""
    errors, previous = [], None
    where = os.path.relpath(path, ROOT)
    for line, figure, spec in anchored_figures(path):
        if figure is None:
            errors.append('%s:%d: no figure before the anchor %r' % (where, line, spec))
            continue
        if spec.startswith('- '):
            continue
        parts = spec.split()
        if len(parts) < 3:
            errors.append('%s:%d: expected fig FILES EXPRESSION FORMAT: %r'
                          % (where, line, spec))
            continue
        files, expression, form = parts[0], ' '.join(parts[1:-1]), parts[-1]
        files = previous if files == '^' else files
        previous = files
        names = dict(HELPERS)
        for name in files.split('+'):
            source = os.path.normpath(os.path.join(os.path.dirname(path), name))
            if not os.path.isfile(source):
                errors.append('%s:%d: %s is not committed' % (where, line, name))
                break
            record = load_record(source)
            names[re.sub(r'\W', '_', os.path.basename(name)[:-len('.json')])] = record
            if '+' not in files:
                names.update(record)
        else:
            try:
                value = eval(expression, dict(names, __builtins__={}))  # noqa: S307
                if form.endswith('d') and isinstance(value, float):
                    value = round(value)
                expected = form % value
            except Exception as error:  # noqa: B902 (any failure is the page's error)
                errors.append('%s:%d: %s: %r' % (where, line, spec, error))
                continue
            if expected.replace(',', '') != figure.replace(',', ''):
                errors.append('%s:%d: the page says %s, %s gives %s' % (
                    where, line, figure, spec, expected))
    return errors


@pytest.mark.parametrize('path', results_pages(), ids=os.path.basename)
def test_every_anchored_figure_equals_its_json(path):
    assert figure_errors(path) == []


def headline_rows():
    """Return the README's headline rows as ``(figure cell, linked page)``."""
    table = [table for table in tables(read(README))
             if any('docs/results/' in row for row in table)][0]
    rows = []
    for row in table:
        cells = [cell.strip() for cell in row.strip('|').split('|')]
        page = re.search(r'\]\((docs/results/\w+\.md)', cells[-1]).group(1)
        rows.append((cells[1], os.path.join(ROOT, page)))
    return rows


def unanchored_headline_numbers(cell, page):
    """Return the numbers of a headline ``cell`` that no anchored figure of ``page`` rounds to."""
    figures = [float(figure.replace(',', '')) for _, figure, _ in anchored_figures(page)
               if figure is not None]
    missing = []
    for match in NUMBER.finditer(cell):
        if EXEMPT.search(cell[:match.start()]):
            continue
        text = match.group().replace(',', '')
        digits = len(text.split('.')[1]) if '.' in text else 0
        if not any(abs(round(figure, digits) - float(text)) < 0.5 * 10 ** -(digits + 3)
                   for figure in figures):
            missing.append(match.group())
    return missing


@pytest.mark.parametrize('cell, page', [
    pytest.param(cell, page, id='row %d (%s)' % (index, os.path.basename(page)))
    for index, (cell, page) in enumerate(headline_rows(), 1)])
def test_every_headline_figure_is_anchored_on_its_page(cell, page):
    missing = unanchored_headline_numbers(cell, page)
    assert missing == [], '%s anchors no figure %s' % (os.path.relpath(page, ROOT), missing)


def test_the_figure_check_fails_on_a_planted_stale_number():
    page = os.path.join(RESULTS, 'reproduction.md')
    anchors = anchored_figures(page)
    texts = [figure for _, figure, _ in anchors]
    line, figure, spec = next(anchor for anchor in anchors
                              if not anchor[2].startswith('- ') and '.' in anchor[1]
                              and texts.count(anchor[1]) == 1)
    digits = len(figure.split('.')[1])
    stale = '%.*f' % (digits, float(figure) + 10 ** -digits)
    lines = read(page).splitlines(keepends=True)
    comment = lines[line - 1].index('<!-- fig %s' % spec)
    head = lines[line - 1][:comment]
    cut = head.rindex(figure)
    lines[line - 1] = head[:cut] + stale + head[cut + len(figure):] + lines[line - 1][comment:]
    with tempfile.TemporaryDirectory() as directory:
        os.symlink(os.path.join(RESULTS, 'data'), os.path.join(directory, 'data'))
        copy = os.path.join(directory, 'reproduction.md')
        with open(copy, 'w') as handle:
            handle.write(read(page))
        assert figure_errors(copy) == []
        assert unanchored_headline_numbers('robust %s %%' % figure, copy) == []
        with open(copy, 'w') as handle:
            handle.write(''.join(lines))
        errors = figure_errors(copy)
        assert len(errors) == 1 and 'the page says %s,' % stale in errors[0], errors
        # A headline quoting the true figure no longer finds it anchored on the page.
        assert unanchored_headline_numbers('robust %s %%' % figure, copy) == [figure]
