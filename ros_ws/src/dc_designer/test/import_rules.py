"""
The import rules of the workspace, read from the sources (AST), and their checker.

Each package part has one job and one direction of imports (docs/interfaces.md, "Layout").
A rule is about a module's own, direct imports; :func:`check` returns every broken rule as
one line ``path:line: message``, so that a test can assert the list is empty and show it.

A module is named by its dotted name (``dc_designer.core.design``); an import's target is
the module it names: ``from a.b import c`` targets ``a.b.c`` when that is a module of the
workspace, else ``a.b``. A module loaded at run time by ``importlib.import_module`` is an
import too (``dynamic``): a literal name targets that module, and a registry's
``import_module('%s.%s' % (__name__, ...))`` targets every module of its package, so the
rules and the cycle check see what a registry loads. Names computed from data (a user's
model class, a task function's module) are not the workspace's structure and are not read.
"""

import ast
from dataclasses import dataclass, field
import glob
import os
import re
import sys

# ROS message and interface packages (imported as e.g. ``sensor_msgs.msg``).
ROS_INTERFACES = ('std_msgs', 'sensor_msgs', 'diagnostic_msgs', 'std_srvs', 'rcl_interfaces',
                  'lifecycle_msgs')
ROS_CLIENT = ('rclpy',) + ROS_INTERFACES
# What the design core must never import: plotting, files, processes, threads, ROS.
CORE_FORBIDDEN = ('matplotlib', 'os', 'sys', 'io', 'pathlib', 'shutil', 'tempfile', 'glob',
                  'subprocess', 'multiprocessing', 'concurrent', 'threading', 'signal',
                  'socket', 'pickle', 'json', 'yaml', 'argparse') + ROS_CLIENT
# The layers of the design core, lowest first: a module imports its own layer or lower.
CORE_LAYERS = (
    ('dc_designer.core.moments', 'dc_designer.core.hull', 'dc_designer.core.certificate',
     'dc_designer.core.evidence', 'dc_designer.core.identification'),
    ('dc_designer.core.sdp',),
    ('dc_designer.core.config', 'dc_designer.core.results', 'dc_designer.core.design',
     'dc_designer.core.relaxations'),
    ('dc_designer.core.scope',),
    ('dc_designer.core.acceptance', 'dc_designer.core.judgement'),
    ('dc_designer.core.relaxations.',),  # the relaxation modules (not the registry)
    ('dc_designer.core.full_design',),  # loads the relaxations
    ('dc_designer.core.redesign', 'dc_designer.core.affine'),
)
SDP_BACKEND = re.compile(r'^dc_designer\.core\.sdp\.\w+_backend$')
SDP_REGISTRY = 'dc_designer.core.sdp'
PURE = ('dc_plant.model', 'dc_plant.stepper', 'dc_plant.config', 'dc_controller.gain',
        'dc_controller.config', 'dc_designer.core', 'dc_designer.recording',
        'dc_designer.experiments', 'dc_designer.worker_pool', 'dc_designer.node.settings',
        'dc_designer.node.worker', 'dc_common.contract', 'dc_common.gain_wire',
        'dc_common.parameters', 'dc_common.validation', 'dc_common.jsonable',
        'dc_common.failure', 'dc_plant.robot', 'dc_controller.supervisor',
        'dc_controller.bridge')
# The parts of the designer package, lowest first: a part imports its own part or a lower
# layer, never a part beside it (the node and the experiments are independent ways to run
# the core) nor above it.
DESIGNER_PARTS = (
    ('dc_designer.core', 'dc_designer.worker_pool'),
    ('dc_designer.recording',),
    ('dc_designer.experiments', 'dc_designer.node'),
    ('dc_designer.harness',),
)
# What the designer takes from the plant package: the models, never the plant node's parts.
PLANT_FOR_DESIGNER = ('dc_plant.model',)
PLOTTING = ('dc_designer.experiments.plots',)


@dataclass(frozen=True)
class Import:
    """
    One import's target in a module: ``target``, ``names`` and ``line``.

    ``top_level``: a module-level statement; ``dynamic``: a module loaded by
    ``importlib.import_module`` (see the module docstring).
    """

    target: str
    names: tuple
    line: int
    top_level: bool
    dynamic: bool = False


@dataclass
class Module:
    """A module of the workspace: its dotted ``name``, ``path`` and ``imports``."""

    name: str
    path: str
    tree: ast.Module
    imports: list = field(default_factory=list)


def under(name, prefixes):
    """Tell whether module ``name`` is one of ``prefixes`` or inside one of them."""
    return any(name == p or name.startswith(p.rstrip('.') + '.') for p in prefixes)


def top(name):
    """Return the top-level package of a dotted name."""
    return name.split('.')[0]


def module_name(package_dir, path):
    """Return the dotted name of ``path`` inside the colcon package at ``package_dir``."""
    parts = os.path.relpath(path, package_dir)[:-len('.py')].split(os.sep)
    return '.'.join(parts[:-1] if parts[-1] == '__init__' else parts)


def _imports(tree, own_name, known):
    """Return the :class:`Import` list of a module (``known``: name -> is a package)."""
    package = own_name if known.get(own_name) else own_name.rpartition('.')[0]
    aliases = _module_aliases(tree, known)
    found = []
    body = {id(stmt) for stmt in tree.body}
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            for alias in node.names:
                found.append(Import(alias.name, (), node.lineno, id(node) in body))
        elif isinstance(node, ast.ImportFrom):
            base = node.module or ''
            if node.level:  # relative: resolved against this module's package
                parts = package.split('.')[:len(package.split('.')) - node.level + 1]
                base = '.'.join(parts + ([base] if base else []))
            names = tuple(alias.name for alias in node.names)
            submodules = [base + '.' + n for n in names if base + '.' + n in known]
            for target in submodules or [base]:
                found.append(Import(target, names, node.lineno, id(node) in body))
        elif _is_import_module(node):
            found += [Import(target, (), node.lineno, False, True)
                      for target in _loaded(node.args[0], own_name, known, aliases)]
    return found


def _module_aliases(tree, known):
    """Return ``{name bound in the module: workspace module}`` of its module-level imports."""
    aliases = {}
    for node in tree.body:
        if isinstance(node, ast.Import):
            aliases.update((alias.asname or alias.name, alias.name) for alias in node.names
                           if alias.name in known)
        elif isinstance(node, ast.ImportFrom) and node.module:
            aliases.update((alias.asname or alias.name, node.module + '.' + alias.name)
                           for alias in node.names if node.module + '.' + alias.name in known)
    return aliases


def _is_import_module(node):
    """Tell whether ``node`` is a call ``importlib.import_module(name)``."""
    return (isinstance(node, ast.Call) and isinstance(node.func, ast.Attribute)
            and node.func.attr == 'import_module' and isinstance(node.func.value, ast.Name)
            and node.func.value.id == 'importlib' and len(node.args) == 1)


def _loaded(argument, own_name, known, aliases):
    """Return the workspace modules an ``import_module(argument)`` of ``own_name`` may load."""
    if isinstance(argument, ast.Constant) and isinstance(argument.value, str):
        return [argument.value] if argument.value in known else []
    # '%s....' % (package.__name__, ...): a loader of the modules of a package (its own
    # __name__ in the package's __init__, or an imported package's).
    if not (isinstance(argument, ast.BinOp) and isinstance(argument.op, ast.Mod)
            and isinstance(argument.left, ast.Constant)
            and str(argument.left.value).startswith('%s.')
            and isinstance(argument.right, ast.Tuple) and argument.right.elts):
        return []
    first = argument.right.elts[0]
    if isinstance(first, ast.Name) and first.id == '__name__':
        package = own_name
    elif isinstance(first, ast.Attribute) and first.attr == '__name__' and \
            isinstance(first.value, ast.Name):
        package = aliases.get(first.value.id)
    else:
        return []
    if not known.get(package):
        return []
    return sorted(name for name in known if name.rpartition('.')[0] == package)


def collect(src_root, packages=None):
    """
    Return ``{name: Module}`` of every Python module of the colcon packages in ``src_root``.

    Parameters
    ----------
    src_root : str
        The workspace's ``src`` directory (one directory per package).
    packages : sequence of str, optional
        Package directories to read (default: every ``dc_*``).

    """
    paths = {}
    for package_dir in sorted(glob.glob(os.path.join(src_root, 'dc_*'))):
        if packages is not None and os.path.basename(package_dir) not in packages:
            continue
        for path in glob.glob(os.path.join(package_dir, 'dc_*', '**', '*.py'), recursive=True):
            paths[module_name(package_dir, path)] = path
    # A module is a package when it is an __init__ (relative imports resolve inside it).
    known = {name: path.endswith('__init__.py') for name, path in paths.items()}
    modules = {}
    for name, path in sorted(paths.items()):
        with open(path) as handle:
            tree = ast.parse(handle.read(), path)
        modules[name] = Module(name, path, tree, _imports(tree, name, known))
    return modules


def part_layer(name):
    """Return the layer index of a designer part's module (:data:`DESIGNER_PARTS`), or ``None``."""
    for index, parts in enumerate(DESIGNER_PARTS):
        if under(name, parts):
            return index
    return None


def part_of(name):
    """Return the designer part (:data:`DESIGNER_PARTS`) module ``name`` is in, or ``None``."""
    return next((part for parts in DESIGNER_PARTS for part in parts if under(name, (part,))),
                None)


def core_layer(name):
    """
    Return the layer index of a design-core module (``None`` outside the core).

    A layer entry ending in ``.`` holds the modules inside that package, not the package.
    """
    for index in reversed(range(len(CORE_LAYERS))):
        for prefix in CORE_LAYERS[index]:
            if (name.startswith(prefix) if prefix.endswith('.') else under(name, (prefix,))):
                return index
    return None


# -- the rules: each returns the message of a broken rule, or None ---------------------------

def rule_common_stands_alone(module, target):
    """Check that dc_common uses numpy, rclpy and message types, no other dc_* package."""
    if under(module, ('dc_common',)) and top(target).startswith('dc_') and \
            top(target) != 'dc_common':
        return 'dc_common imports no other dc_* package'


def rule_packages_one_way(module, target):
    """Check that dc_plant and dc_controller never import each other or the designer."""
    allowed = {'dc_common': {'dc_common'}, 'dc_plant': {'dc_common', 'dc_plant'},
               'dc_controller': {'dc_common', 'dc_controller'}}.get(top(module))
    if allowed is not None and top(target).startswith('dc_') and top(target) not in allowed:
        return '%s imports only %s' % (top(module), ', '.join(sorted(allowed)))


def rule_pure_parts_without_ros(module, target):
    """Check that models, stepper, gain, core, recording, experiments never import ROS."""
    if under(module, PURE) and top(target) in ROS_CLIENT:
        return 'a pure module (no rclpy or message types) imports %s' % top(target)


def rule_core_stays_below(module, target):
    """Check that the core imports no plotting, files, processes, ROS, nor any part above it."""
    if not under(module, ('dc_designer.core',)):
        return None
    if top(target) in CORE_FORBIDDEN:
        return 'the design core imports no %s' % top(target)
    if top(target).startswith('dc_') and not under(target, (
            'dc_designer.core', 'dc_common.validation', 'dc_common.jsonable',
            'dc_common.failure', 'dc_plant.model')):
        return ('the design core imports only itself, dc_common.validation, '
                'dc_common.jsonable, dc_common.failure and dc_plant.model')


def rule_core_layers(module, target):
    """Check that inside the core imports run one way (:data:`CORE_LAYERS`, lowest first)."""
    own, other = core_layer(module), core_layer(target)
    if own is not None and other is not None and other > own:
        return 'core layer %d imports layer %d (imports run one way, lowest first)' % (
            own, other)


def rule_backends_alone(module, target):
    """Check that a backend imports the spec (and conic form) only, and none imports it."""
    if SDP_BACKEND.match(target) and target != module and module != SDP_REGISTRY:
        return 'SDP backends are loaded by the registry only (%s)' % SDP_REGISTRY
    if SDP_BACKEND.match(module) and under(target, ('dc_designer',)) and target not in (
            'dc_designer.core.sdp.spec', 'dc_designer.core.sdp.conic'):
        return 'an SDP backend imports only dc_designer.core.sdp.spec and .conic'


def rule_optional_solvers(module, target):
    """Check that cvxpy and clarabel are imported by their backend module only."""
    for solver in ('cvxpy', 'clarabel'):
        if top(target) == solver and module != 'dc_designer.core.sdp.%s_backend' % solver:
            return '%s is imported only by dc_designer.core.sdp.%s_backend' % (solver, solver)


def rule_plotting(module, target):
    """Check that matplotlib is imported in the plotting module only."""
    if top(target) == 'matplotlib' and not under(module, PLOTTING):
        return 'matplotlib is imported only in %s' % ', '.join(PLOTTING)


def rule_designer_parts(module, target):
    """Check that the designer's parts import one way (:data:`DESIGNER_PARTS`, lowest first)."""
    own, other = part_layer(module), part_layer(target)
    if own is None or other is None:
        return None
    if other > own:
        return 'designer part %s (layer %d) imports %s (layer %d): parts import downwards' % (
            part_of(module), own, part_of(target), other)
    if other == own and part_of(module) != part_of(target):
        return 'designer part %s imports %s beside it (parts of one layer are independent)' % (
            part_of(module), part_of(target))


def rule_designer_takes_plant_models(module, target):
    """Check that the designer takes only the models of dc_plant (not its node's parts)."""
    if under(module, ('dc_designer',)) and top(target) == 'dc_plant' and \
            not under(target, PLANT_FOR_DESIGNER):
        return 'dc_designer imports only %s of dc_plant' % ', '.join(PLANT_FOR_DESIGNER)


def rule_harness_outside(module, target):
    """Check that the harness (DDS and JSON to the nodes) never imports the node part."""
    if under(module, ('dc_designer.harness',)) and under(target, ('dc_designer.node',)):
        return 'the harness never imports dc_designer.node'


RULES = (rule_common_stands_alone, rule_packages_one_way, rule_pure_parts_without_ros,
         rule_core_stays_below, rule_core_layers, rule_backends_alone, rule_optional_solvers,
         rule_plotting, rule_designer_parts, rule_designer_takes_plant_models,
         rule_harness_outside)


# -- checks over whole modules -----------------------------------------------------------------

def function_local_imports(module):
    """Return the lines of import statements that are not at module level."""
    return sorted(imp.line for imp in module.imports if not imp.top_level and not imp.dynamic)


def private_names_used(module, modules):
    """Return ``(line, text)`` of every private name of another dc_* module it uses."""
    aliases = {}
    used = []
    for node in module.tree.body:
        if isinstance(node, ast.Import):
            for alias in node.names:
                aliases[alias.asname or alias.name] = alias.name
        elif isinstance(node, ast.ImportFrom) and node.module:
            for alias in node.names:
                if alias.name.startswith('_') and not alias.name.startswith('__') and \
                        top(node.module).startswith('dc_'):
                    used.append((node.lineno, '%s.%s' % (node.module, alias.name)))
                if '%s.%s' % (node.module, alias.name) in modules:
                    aliases[alias.asname or alias.name] = '%s.%s' % (node.module, alias.name)
    for node in ast.walk(module.tree):
        if isinstance(node, ast.Attribute) and isinstance(node.value, ast.Name) and \
                node.value.id in aliases and node.attr.startswith('_') and \
                not node.attr.startswith('__') and top(aliases[node.value.id]).startswith('dc_'):
            used.append((node.lineno, '%s.%s' % (aliases[node.value.id], node.attr)))
    return used


def import_cycles(modules):
    """
    Return the cycles of imports between workspace modules (Tarjan).

    Module-level imports and the modules a registry loads (``dynamic``): a relaxation the
    design loads that imports the design back is a cycle of calls all the same.
    """
    graph = {name: sorted({imp.target for imp in module.imports
                           if (imp.top_level or imp.dynamic) and imp.target in modules
                           and imp.target != name})
             for name, module in modules.items()}
    index, low, stack, on_stack, cycles = {}, {}, [], set(), []

    def visit(node):
        index[node] = low[node] = len(index)
        stack.append(node)
        on_stack.add(node)
        for succ in graph[node]:
            if succ not in index:
                visit(succ)
                low[node] = min(low[node], low[succ])
            elif succ in on_stack:
                low[node] = min(low[node], index[succ])
        if low[node] == index[node]:
            component = []
            while True:
                item = stack.pop()
                on_stack.discard(item)
                component.append(item)
                if item == node:
                    break
            if len(component) > 1:
                cycles.append(sorted(component))

    recursion = sys.getrecursionlimit()
    sys.setrecursionlimit(max(recursion, 10 * len(graph) + 100))
    try:
        for node in sorted(graph):
            if node not in index:
                visit(node)
    finally:
        sys.setrecursionlimit(recursion)
    return cycles


def check(modules, rules=RULES,
          private_checked=('dc_common', 'dc_plant', 'dc_controller', 'dc_designer')):
    """
    Return every broken rule as ``path:line: module -> target: message``, sorted.

    Parameters
    ----------
    modules : dict
        ``{name: Module}`` from :func:`collect`.
    rules : sequence of callable
        ``rule(module, target)`` returning a message when the import breaks it.
    private_checked : sequence of str
        The parts that may not use another module's private names (default: all; the
        harness in particular calls the core's public API only).

    """
    out = []
    for name, module in sorted(modules.items()):
        for imp in module.imports:
            for rule in rules:
                message = rule(name, imp.target)
                if message:
                    out.append('%s:%d: %s -> %s: %s' % (module.path, imp.line, name,
                                                        imp.target, message))
        for line in function_local_imports(module):
            out.append('%s:%d: %s: an import inside a function or class (imports are '
                       'module-level; the registries load optional modules)'
                       % (module.path, line, name))
        if under(name, private_checked):
            for line, text in private_names_used(module, modules):
                message = 'uses the private name %s' % text
                out.append('%s:%d: %s %s' % (module.path, line, name, message))
    for cycle in import_cycles(modules):
        out.append('import cycle: %s' % ' <-> '.join(cycle))
    return sorted(out)


# -- manifests ---------------------------------------------------------------------------------

# Import name -> rosdep key, where they differ (ROS packages and dc_* are their own keys).
ROSDEP_KEYS = {'numpy': 'python3-numpy', 'scipy': 'python3-scipy', 'yaml': 'python3-yaml',
               'matplotlib': 'python3-matplotlib', 'pytest': 'python3-pytest',
               'psutil': 'python3-psutil', 'tqdm': 'python3-tqdm'}
ROS_PACKAGES = ROS_CLIENT + ('launch', 'launch_ros', 'ament_index_python', 'ament_flake8',
                             'ament_pep257')
# No rosdep key installs these at the pinned versions: package.xml names them in a comment
# ``<!-- pip: name ... -->`` and the README gives the pip command.
PIP_ONLY = ('cvxpy', 'clarabel', 'rosbags', 'mcap', 'mcap_ros2', 'distributed', 'mujoco')


def dependency_key(name):
    """Return the rosdep key of top-level import ``name``, ``'pip:name'`` or ``None`` (stdlib)."""
    if name in sys.stdlib_module_names:
        return None
    if name in PIP_ONLY:
        return 'pip:' + name
    if name in ROSDEP_KEYS:
        return ROSDEP_KEYS[name]
    if name in ROS_PACKAGES or name.startswith('dc_'):
        return name
    raise KeyError('no rosdep key known for the import %r: add it to ROSDEP_KEYS' % name)


def declared_dependencies(package_xml):
    """Return ``(run, test)`` keys of a package.xml; ``pip:`` names from its pip comments."""
    with open(package_xml) as handle:
        text = handle.read()
    run = set(re.findall(r'<(?:exec_)?depend>([^<]+)</(?:exec_)?depend>', text))
    test = set(re.findall(r'<test_depend>([^<]+)</test_depend>', text))
    for comment in re.findall(r'<!--\s*pip:(.*?)-->', text, re.S):
        run |= {'pip:' + word for word in comment.split('(')[0].split()}
    for comment in re.findall(r'<!--\s*pip test:(.*?)-->', text, re.S):
        test |= {'pip:' + word for word in comment.split('(')[0].split()}
    return run, test


def _launched_packages(package_dir):
    """Return the packages whose executables this package's launch files start."""
    found = set()
    for path in glob.glob(os.path.join(package_dir, 'launch', '*.py')):
        with open(path) as handle:
            found |= set(re.findall(r"package='([a-z_0-9]+)'", handle.read()))
    return found


def _file_imports(paths):
    names = set()
    for path in paths:
        with open(path) as handle:
            tree = ast.parse(handle.read(), path)
        for node in ast.walk(tree):
            if isinstance(node, ast.Import):
                names |= {top(alias.name) for alias in node.names}
            elif isinstance(node, ast.ImportFrom) and node.module and not node.level:
                names.add(top(node.module))
    return names


def manifest_problems(package_dir, extra_run=()):
    """
    Return how a package's package.xml differs from what its code imports and starts.

    Run dependencies: the imports of the package's modules and launch files, the packages
    its launch files start and ``extra_run`` (e.g. the packages the harness starts); test
    dependencies: what its tests import beyond those. Returns lines, empty when true.
    """
    name = os.path.basename(package_dir)
    code = glob.glob(os.path.join(package_dir, name, '**', '*.py'), recursive=True) + \
        glob.glob(os.path.join(package_dir, 'launch', '*.py'))
    tests = glob.glob(os.path.join(package_dir, 'test', '*.py'))
    local = {os.path.basename(p)[:-3] for p in tests}  # test helper modules
    run = {dependency_key(n) for n in _file_imports(code)} | _launched_packages(package_dir)
    run |= set(extra_run)
    run -= {None, name}
    test = {dependency_key(n) for n in _file_imports(tests) - local} - run - {None, name}
    declared_run, declared_test = declared_dependencies(os.path.join(package_dir,
                                                                     'package.xml'))
    out = []
    for key in sorted(run - declared_run):
        out.append('%s/package.xml: the code needs %s, not declared' % (name, key))
    for key in sorted(declared_run - run):
        out.append('%s/package.xml: declares %s, which the code does not use' % (name, key))
    for key in sorted(test - declared_test):
        out.append('%s/package.xml: the tests need %s, not a test_depend' % (name, key))
    for key in sorted(declared_test - test):
        out.append('%s/package.xml: test_depend %s, which the tests do not use' % (name, key))
    return out
