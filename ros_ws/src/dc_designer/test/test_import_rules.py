"""
The workspace's import rules and manifests, read from the sources (see ``import_rules.py``).

``test_workspace_*`` hold the real sources to the rules; the ``test_checker_*`` tests build
small workspaces that break one rule each and show that the checker reports it, so that a
green run means the rules hold, not that the checker reads nothing.
"""

import os
from pathlib import Path
import shutil
import subprocess
import sys
import textwrap

import import_rules
import pytest

SRC = os.path.abspath(os.path.join(os.path.dirname(__file__), '..', '..'))
PACKAGES = ('dc_common', 'dc_plant', 'dc_controller', 'dc_designer')
# The packages whose executables the harness starts (dc_designer.harness.processes.NODES).
HARNESS_STARTS = {'dc_designer': ('dc_plant', 'dc_controller')}


@pytest.fixture(scope='module')
def workspace():
    return import_rules.collect(SRC)


def test_workspace_is_read_whole(workspace):
    for name in ('dc_common.contract', 'dc_plant.model.models', 'dc_controller.gain',
                 'dc_designer.core.design', 'dc_designer.core.sdp.cvxpy_backend',
                 'dc_designer.core.relaxations.fixedpoint', 'dc_designer.node.designer_node',
                 'dc_designer.harness.bench'):
        assert name in workspace, name
    assert sum(len(module.imports) for module in workspace.values()) > 300


def test_workspace_keeps_every_import_rule(workspace):
    broken = import_rules.check(workspace)
    assert broken == [], '\n'.join(broken)


def test_workspace_core_layers_are_all_assigned(workspace):
    core = [name for name in workspace if name.startswith('dc_designer.core.')]
    assert core and all(import_rules.core_layer(name) is not None for name in core), \
        [name for name in core if import_rules.core_layer(name) is None]


def test_workspace_designer_parts_are_all_assigned(workspace):
    parts = [name for name in workspace if name.startswith('dc_designer.')]
    assert parts and all(import_rules.part_layer(name) is not None for name in parts), \
        [name for name in parts if import_rules.part_layer(name) is None]


def test_workspace_registries_are_read_with_what_they_load(workspace):
    # The loads through importlib are imports of the rules and of the cycle check.
    loaded = {imp.target for imp in workspace['dc_designer.core.full_design'].imports
              if imp.dynamic}
    assert {'dc_designer.core.relaxations.fixedpoint', 'dc_designer.core.relaxations.trim',
            'dc_designer.core.relaxations.soft'} <= loaded
    assert 'dc_designer.core.sdp.clarabel_backend' in {
        imp.target for imp in workspace['dc_designer.core.sdp'].imports if imp.dynamic}


@pytest.mark.parametrize('package', PACKAGES)
def test_manifest_lists_what_the_code_imports(package):
    problems = import_rules.manifest_problems(os.path.join(SRC, package),
                                              HARNESS_STARTS.get(package, ()))
    assert problems == [], '\n'.join(problems)


def test_a_clarabel_design_never_imports_cvxpy():
    # Run time, not only the source: the registry loads the chosen backend alone.
    code = textwrap.dedent("""
        import sys
        import numpy as np
        from dc_designer.core.config import DesignConfig
        from dc_designer.core.full_design import design_from_data
        from dc_plant.model.models import make_model
        rng = np.random.default_rng(0)
        X, U = rng.normal(size=(200, 2)) * 0.1, rng.normal(size=(200, 1)) * 0.1
        result = design_from_data(X, U, make_model('paper_example'),
                                  DesignConfig(formulation='dc', gamma=10.0))
        print(result.status, 'cvxpy' in sys.modules, 'clarabel' in sys.modules)
    """)
    done = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=120, check=True)
    status, cvxpy_loaded, clarabel_loaded = done.stdout.split()
    assert status in ('optimal', 'infeasible'), done.stdout  # a solve ran either way
    assert (cvxpy_loaded, clarabel_loaded) == ('False', 'True'), done.stdout


# -- the checker fails on deliberate violations ------------------------------------------------

def write_workspace(root, files):
    """Write ``{relative path: source}`` under ``root`` (``__init__.py`` files added)."""
    for relative, source in files.items():
        path = os.path.join(root, relative)
        os.makedirs(os.path.dirname(path), exist_ok=True)
        with open(path, 'w') as handle:
            handle.write(textwrap.dedent(source))
        directory = os.path.dirname(path)
        while os.path.basename(os.path.dirname(directory)).startswith('dc_'):
            init = os.path.join(directory, '__init__.py')
            if not os.path.exists(init):
                open(init, 'w').close()
            directory = os.path.dirname(directory)
    return import_rules.collect(str(root))


CLEAN = {
    'dc_common/dc_common/validation.py': 'import numpy\n',
    'dc_plant/dc_plant/model/models.py': 'from dc_common.validation import numpy\n',
    'dc_designer/dc_designer/core/moments.py': 'import numpy\n',
    'dc_designer/dc_designer/core/sdp/spec.py': 'from dc_designer.core import moments\n',
    'dc_designer/dc_designer/core/design.py': 'from dc_designer.core.sdp import spec\n',
    'dc_designer/dc_designer/core/redesign.py': 'from dc_designer.core import design\n',
}
VIOLATIONS = {
    'common imports the plant': (
        {'dc_common/dc_common/contract.py': 'from dc_plant.model import models\n'},
        'dc_common imports no other dc_* package'),
    'controller imports the simulator': (
        {'dc_controller/dc_controller/gain.py': 'from dc_plant.model.models import x\n'},
        'dc_controller imports only dc_common, dc_controller'),
    'pure module imports rclpy': (
        {'dc_plant/dc_plant/stepper.py': 'import rclpy\n'},
        'a pure module (no rclpy or message types) imports rclpy'),
    'core imports matplotlib': (
        {'dc_designer/dc_designer/core/hull.py': 'import matplotlib.pyplot as plt\n'},
        'the design core imports no matplotlib'),
    'core starts processes': (
        {'dc_designer/dc_designer/core/hull.py': 'import subprocess\n'},
        'the design core imports no subprocess'),
    'core imports the node': (
        {'dc_designer/dc_designer/core/hull.py': 'from dc_designer.node import worker\n',
         'dc_designer/dc_designer/node/worker.py': 'import os\n'},
        'the design core imports only itself'),
    'core layer upwards': (
        {'dc_designer/dc_designer/core/moments.py': 'from dc_designer.core import design\n'},
        'core layer 0 imports layer 2'),
    'backend imports a backend': (
        {'dc_designer/dc_designer/core/sdp/cvxpy_backend.py': 'import cvxpy\n',
         'dc_designer/dc_designer/core/sdp/other_backend.py':
            'from dc_designer.core.sdp import cvxpy_backend\n'},
        'SDP backends are loaded by the registry only'),
    'cvxpy outside its backend': (
        {'dc_designer/dc_designer/core/design.py': 'import cvxpy\n'},
        'cvxpy is imported only by dc_designer.core.sdp.cvxpy_backend'),
    'matplotlib outside the plots': (
        {'dc_designer/dc_designer/experiments/iterate.py': 'import matplotlib\n'},
        'matplotlib is imported only in dc_designer.experiments.plots'),
    'harness imports the node': (
        {'dc_designer/dc_designer/harness/bench.py':
            'from dc_designer.node.settings import x\n',
         'dc_designer/dc_designer/node/settings.py': 'x = 1\n'},
        'the harness never imports dc_designer.node'),
    'function-local import': (
        {'dc_designer/dc_designer/core/hull.py': 'def f():\n    import numpy\n'},
        'an import inside a function or class'),
    'private name of another module': (
        {'dc_designer/dc_designer/harness/bench.py':
            'from dc_designer.core import design\ndesign._private()\n'},
        'uses the private name dc_designer.core.design._private'),
    'import cycle': (
        {'dc_designer/dc_designer/core/hull.py': 'from dc_designer.core import moments\n',
         'dc_designer/dc_designer/core/moments.py': 'from dc_designer.core import hull\n'},
        'import cycle: dc_designer.core.hull <-> dc_designer.core.moments'),
    'recording imports the experiments': (
        {'dc_designer/dc_designer/recording/bags.py':
            'from dc_designer.experiments.parallel import spawn_pool\n',
         'dc_designer/dc_designer/experiments/parallel.py': 'import os\n'},
        'designer part dc_designer.recording (layer 1) imports dc_designer.experiments '
        '(layer 2)'),
    'node imports the experiments': (
        {'dc_designer/dc_designer/node/worker.py':
            'from dc_designer.experiments.parallel import spawn_pool\n',
         'dc_designer/dc_designer/experiments/parallel.py': 'import os\n'},
        'designer part dc_designer.node imports dc_designer.experiments beside it'),
    'experiments import the node': (
        {'dc_designer/dc_designer/experiments/sweep.py':
            'from dc_designer.node.settings import x\n',
         'dc_designer/dc_designer/node/settings.py': 'x = 1\n'},
        'designer part dc_designer.experiments imports dc_designer.node beside it'),
    'experiments import the harness': (
        {'dc_designer/dc_designer/experiments/sweep.py': 'from dc_designer.harness import x\n',
         'dc_designer/dc_designer/harness/x.py': 'x = 1\n'},
        'designer part dc_designer.experiments (layer 2) imports dc_designer.harness '
        '(layer 3)'),
    'node imports the plant node configuration': (
        {'dc_designer/dc_designer/node/settings.py':
            'from dc_plant.config import model_parameters\n',
         'dc_plant/dc_plant/config.py': 'model_parameters = 1\n'},
        'dc_designer imports only dc_plant.model of dc_plant'),
    'importlib load of a part beside': (
        {'dc_designer/dc_designer/node/worker.py':
            "import importlib\nimportlib.import_module('dc_designer.experiments.sweep')\n",
         'dc_designer/dc_designer/experiments/sweep.py': 'import os\n'},
        'designer part dc_designer.node imports dc_designer.experiments beside it'),
    'relaxation loaded through importlib imports the redesign': (
        {'dc_designer/dc_designer/core/full_design.py':
            'import importlib\nfrom dc_designer.core import relaxations\n\n\n'
            'def load(name):\n'
            "    return importlib.import_module('%s.%s' % (relaxations.__name__, name))\n",
         'dc_designer/dc_designer/core/relaxations/__init__.py': 'NONE = 1\n',
         'dc_designer/dc_designer/core/relaxations/trim.py':
            'from dc_designer.core import redesign\n',
         'dc_designer/dc_designer/core/redesign.py':
            'from dc_designer.core import full_design\n'},
        'import cycle: dc_designer.core.full_design <-> dc_designer.core.redesign <-> '
        'dc_designer.core.relaxations.trim'),
    'registry below the relaxations it loads': (
        {'dc_designer/dc_designer/core/relaxations/__init__.py':
            'import importlib\n\n\ndef load(name):\n'
            "    return importlib.import_module('%s.%s' % (__name__, name))\n",
         'dc_designer/dc_designer/core/relaxations/trim.py': 'import numpy\n'},
        'core layer 2 imports layer 5'),
}


def test_checker_passes_the_clean_workspace(tmp_path):
    assert import_rules.check(write_workspace(tmp_path, CLEAN)) == []


@pytest.mark.parametrize('case', sorted(VIOLATIONS))
def test_checker_reports_a_deliberate_violation(tmp_path, case):
    files, expected = VIOLATIONS[case]
    broken = import_rules.check(write_workspace(tmp_path, dict(CLEAN, **files)))
    assert len(broken) >= 1 and any(expected in line for line in broken), broken


# One import appended to a real module of a copy of the workspace, for each part: the
# checker reads the real tree and fails on the one planted line.
PLANTED = {
    'recording': ('dc_designer/dc_designer/recording/bags.py',
                  'from dc_designer.experiments.parallel import run_tasks',
                  'dc_designer.recording (layer 1) imports dc_designer.experiments (layer 2)'),
    'node': ('dc_designer/dc_designer/node/worker.py',
             'from dc_designer.experiments.parallel import run_tasks',
             'dc_designer.node imports dc_designer.experiments beside it'),
    'node settings': ('dc_designer/dc_designer/node/settings.py',
                      'from dc_plant.config import plant_config',
                      'dc_designer imports only dc_plant.model of dc_plant'),
    'experiments': ('dc_designer/dc_designer/experiments/sweep.py',
                    'from dc_designer.node.settings import designer_settings',
                    'dc_designer.experiments imports dc_designer.node beside it'),
    'harness': ('dc_designer/dc_designer/harness/bench.py',
                'from dc_designer.node import worker',
                'the harness never imports dc_designer.node'),
    'relaxation': ('dc_designer/dc_designer/core/relaxations/trim.py',
                   'from dc_designer.core.redesign import redesign_step',
                   'import cycle: '),
    'core': ('dc_designer/dc_designer/core/design.py',
             'from dc_designer.recording.bags import write_bag',
             'the design core imports only itself'),
    'contract': ('dc_common/dc_common/contract.py', 'from rclpy.qos import QoSProfile',
                 'a pure module (no rclpy or message types) imports rclpy'),
    'gain wire format': ('dc_common/dc_common/gain_wire.py',
                         'from std_msgs.msg import Float64MultiArray',
                         'a pure module (no rclpy or message types) imports std_msgs'),
}


@pytest.fixture(scope='module')
def workspace_copy(tmp_path_factory):
    root = tmp_path_factory.mktemp('workspace')
    for package in PACKAGES:
        shutil.copytree(os.path.join(SRC, package, package), root / package / package,
                        ignore=shutil.ignore_patterns('__pycache__'))
    assert import_rules.check(import_rules.collect(str(root))) == []  # the copy is clean
    return root


@pytest.fixture(scope='module')
def planted_report(workspace_copy):
    """
    Plant every line of :data:`PLANTED` (one file each) in the copy; check it once.

    Return ``{part: (path, line number)}`` of the planted lines and the checker's report.
    The checker reads the whole tree and reports every broken rule (it stops at none), and
    an import's rules depend on its own module alone (the workspace's module names, which a
    planted import does not change, resolve its target): each planted line is reported as
    if it were planted alone. Only the cycle check sees the whole graph; its test asserts
    the cycle through the planted import's two ends.
    """
    assert len({relative for relative, _, _ in PLANTED.values()}) == len(PLANTED)
    originals, where = {}, {}
    try:
        for part, (relative, line, _) in PLANTED.items():
            path = workspace_copy / relative
            originals[path] = path.read_text()
            where[part] = (str(path), len((originals[path] + '\n').splitlines()) + 1)
            path.write_text(originals[path] + '\n' + line + '\n')
        broken = import_rules.check(import_rules.collect(str(workspace_copy)))
    finally:
        for path, original in originals.items():
            path.write_text(original)
    return where, broken


def test_checker_reports_only_the_lines_planted_in_the_copy(planted_report):
    where, broken = planted_report
    planted = {'%s:%d: ' % place for place in where.values()}
    assert broken and all(line.startswith('import cycle: ') or
                          any(line.startswith(prefix) for prefix in planted)
                          for line in broken), broken


@pytest.mark.parametrize('part', sorted(PLANTED))
def test_checker_fails_on_a_violation_planted_in_a_copy_of_the_workspace(planted_report, part):
    where, broken = planted_report
    relative, planted, expected = PLANTED[part]
    if expected == 'import cycle: ':
        # The cycle holds the planted import's module and its target ('from target import').
        ends = {'.'.join(Path(relative).with_suffix('').parts[1:]), planted.split()[1]}
        assert any(line.startswith(expected) and ends <= set(line[len(expected):].split(
            ' <-> ')) for line in broken), (ends, broken)
    else:
        prefix = '%s:%d: ' % where[part]
        assert any(line.startswith(prefix) and expected in line for line in broken), broken


MANIFEST = """<?xml version="1.0"?>
<package format="3">
  <name>dc_plant</name>
  %s
  <!-- pip: cvxpy (no rosdep key) -->
  <test_depend>python3-pytest</test_depend>
</package>
"""


@pytest.mark.parametrize('declared, expected', [
    ('<exec_depend>python3-numpy</exec_depend><exec_depend>rclpy</exec_depend>', []),
    ('<exec_depend>python3-numpy</exec_depend>',
     ['dc_plant/package.xml: the code needs rclpy, not declared']),
    ('<exec_depend>python3-numpy</exec_depend><exec_depend>rclpy</exec_depend>'
     '<exec_depend>python3-scipy</exec_depend>',
     ['dc_plant/package.xml: declares python3-scipy, which the code does not use']),
])
def test_checker_reports_a_manifest_that_drifted(tmp_path, declared, expected):
    package = tmp_path / 'dc_plant'
    code = 'import numpy\nimport rclpy\nimport cvxpy\n'
    write_workspace(tmp_path, {'dc_plant/dc_plant/node.py': code,
                               'dc_plant/test/test_node.py': 'import pytest\n'})
    (package / 'package.xml').write_text(MANIFEST % declared)
    assert import_rules.manifest_problems(str(package)) == expected
