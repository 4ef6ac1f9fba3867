"""
Checks of the launch file and the parameter file shipped in share/dc_designer.

``launch`` is not among the wheels here, so the launch file is read with ``ast``: it must
name executables that the packages' ``setup.py`` entry points provide, keep discovery on
localhost, and its default parameter file (its own expression, evaluated with the real
``ament_index_python``) must be the installed file that ``make demo`` runs. The parameter
file is loaded the way ROS loads it (``--params-file`` through rcl's YAML parser) and every
node is constructed from it: each parameter must be declared by its node and accepted.
"""

import argparse
import ast
import os

from ament_index_python.packages import get_package_share_directory
from dc_common.parameters import ParameterError
from dc_controller.controller_node import ControllerNode
from dc_designer.harness.live_demo import (build_parser, demo_parameters, RUN_LOCAL,
                                           shipped_parameters)
from dc_designer.harness.processes import find_install_root
from dc_designer.node.designer_node import DesignerNode
from dc_plant.plant_node import PlantNode
import pytest
import rclpy
from rclpy.context import Context
import yaml

PACKAGE_DIR = os.path.dirname(os.path.dirname(os.path.abspath(__file__)))
SRC_DIR = os.path.dirname(PACKAGE_DIR)
LAUNCH_FILE = os.path.join(PACKAGE_DIR, 'launch', 'live_loop.launch.py')
PARAMS_FILE = os.path.join(PACKAGE_DIR, 'config', 'live_loop.params.yaml')
NODES = {'dc_plant': ('dc_plant', 'plant'), 'dc_controller': ('dc_controller', 'controller'),
         'dc_designer': ('dc_designer', 'designer')}


def call_name(node):
    """Return the called name of an ``ast.Call`` (``Node``, ``SetEnvironmentVariable``)."""
    func = node.func
    return func.id if isinstance(func, ast.Name) else getattr(func, 'attr', None)


def launch_calls(name):
    """Return the ``ast.Call`` nodes of the launch file that call ``name``."""
    tree = ast.parse(open(LAUNCH_FILE).read(), LAUNCH_FILE)
    return [node for node in ast.walk(tree)
            if isinstance(node, ast.Call) and call_name(node) == name]


def keywords(call):
    """Return the literal keyword arguments of a call (non-literals as their ast)."""
    out = {}
    for keyword in call.keywords:
        try:
            out[keyword.arg] = ast.literal_eval(keyword.value)
        except ValueError:
            out[keyword.arg] = keyword.value
    return out


def entry_points(package):
    """Return ``{executable: 'module:function'}`` from a package's setup.py."""
    path = os.path.join(SRC_DIR, package, 'setup.py')
    tree = ast.parse(open(path).read(), path)
    for node in ast.walk(tree):
        if isinstance(node, ast.Dict):
            for key, value in zip(node.keys, node.values):
                if isinstance(key, ast.Constant) and key.value == 'console_scripts':
                    scripts = ast.literal_eval(value)
                    return dict((part.strip() for part in line.split('=', 1))
                                for line in scripts)
    raise AssertionError('%s declares no console_scripts' % path)


def test_launch_file_names_existing_executables():
    nodes = launch_calls('Node')
    assert len(nodes) == 3
    seen = {}
    for call in nodes:
        args = keywords(call)
        package, executable, name = args['package'], args['executable'], args['name']
        points = entry_points(package)
        assert executable in points, '%s has no executable %s' % (package, executable)
        module, function = points[executable].split(':')
        module_path = os.path.join(SRC_DIR, package, *module.split('.')) + '.py'
        assert os.path.exists(module_path), module_path
        tree = ast.parse(open(module_path).read(), module_path)
        assert function in {node.name for node in tree.body
                            if isinstance(node, ast.FunctionDef)}, (module_path, function)
        parameters = args['parameters']
        assert isinstance(parameters, ast.List) and \
            ast.unparse(parameters.elts[0]) == 'params_file', 'parameters=[params_file]'
        seen[name] = (package, executable)
    assert seen == NODES


def test_launch_file_keeps_discovery_on_localhost_and_declares_params_file():
    settings = launch_calls('SetEnvironmentVariable')
    assert len(settings) == 1
    call = settings[0]
    assert ast.literal_eval(call.args[0]) == 'ROS_AUTOMATIC_DISCOVERY_RANGE'
    value = call.args[1]
    assert isinstance(value, ast.Call) and call_name(value) == 'EnvironmentVariable'
    assert ast.literal_eval(value.args[0]) == 'ROS_AUTOMATIC_DISCOVERY_RANGE'
    assert keywords(value)['default_value'] == 'LOCALHOST', 'a range the caller set wins'
    arguments = launch_calls('DeclareLaunchArgument')
    assert [ast.literal_eval(call.args[0]) for call in arguments] == ['params_file']
    default = ast.unparse(keywords(arguments[0])['default_value'])
    assert default == 'default_params'


def default_params_path():
    """Evaluate the launch file's own ``default_params`` expression with the real functions."""
    tree = ast.parse(open(LAUNCH_FILE).read(), LAUNCH_FILE)
    (assignment,) = [node for node in ast.walk(tree) if isinstance(node, ast.Assign)
                     and [ast.unparse(target) for target in node.targets] == ['default_params']]
    expression = compile(ast.Expression(assignment.value), LAUNCH_FILE, 'eval')
    return eval(expression, {'os': os,
                             'get_package_share_directory': get_package_share_directory})


def test_the_default_parameter_file_is_the_installed_one_the_demo_runs():
    path = default_params_path()
    demo_path = os.path.join(find_install_root(), 'dc_designer', 'share', 'dc_designer',
                             'config', 'live_loop.params.yaml')
    assert os.path.samefile(path, demo_path)
    assert open(path).read() == open(PARAMS_FILE).read(), 'the install is the source'
    launch_dir = os.path.join(get_package_share_directory('dc_designer'), 'launch')
    assert open(os.path.join(launch_dir, 'live_loop.launch.py')).read() == \
        open(LAUNCH_FILE).read()


def test_the_demo_runs_the_shipped_parameters_unchanged():
    # make demo (no options): every node parameter is the launch file's, but the designer's
    # files, which go to the run's own directory.
    args = build_parser().parse_args([])
    shipped = shipped_parameters(find_install_root())
    params = demo_parameters(args, shipped, '/tmp/run')
    for role, values in params.items():
        expected = dict(shipped[role], **RUN_LOCAL.get(role, {}))
        if role == 'designer':
            expected['output_dir'] = '/tmp/run'
        assert values == expected, role
    assert set(RUN_LOCAL) == {'designer'} and set(RUN_LOCAL['designer']) == {'persist_every'}
    options = argparse.Namespace(**dict(vars(args), relax='trim', K0='-0.1,-1', seed=7))
    changed = demo_parameters(options, shipped, '/tmp/run')
    assert changed['designer']['relax'] == 'trim' and changed['controller']['K'] == [-0.1, -1]
    assert (changed['plant']['seed'], changed['controller']['seed']) == (7, 8)


def test_the_shipped_designer_can_publish_on_the_paper_example():
    # relax 'none' answers infeasible on the paper example forever; the measured
    # configuration is the soft relaxation behind the acceptance test.
    designer = yaml.safe_load(open(PARAMS_FILE))['dc_designer']['ros__parameters']
    assert designer['model'] == 'paper_example' and designer['formulation'] == 'dc'
    assert designer['relax'] == 'soft' and designer['accept'] == 'simulate'
    assert designer['window'] == 2000 and designer['gamma'] == 10.0


def test_launch_file_imports_only_launch_packages():
    tree = ast.parse(open(LAUNCH_FILE).read(), LAUNCH_FILE)
    modules = set()
    for node in ast.walk(tree):
        if isinstance(node, ast.Import):
            modules.update(alias.name.split('.')[0] for alias in node.names)
        elif isinstance(node, ast.ImportFrom):
            modules.add(node.module.split('.')[0])
    assert modules <= {'os', 'launch', 'launch_ros', 'ament_index_python'}, modules


def test_params_file_has_one_section_per_node():
    data = yaml.safe_load(open(PARAMS_FILE))
    assert set(data) == set(NODES)
    for name, section in data.items():
        assert set(section) == {'ros__parameters'}, name
    designer = data['dc_designer']['ros__parameters']
    assert designer['model'] == 'paper_example' and designer['formulation'] == 'dc'
    assert designer['gamma'] == 10.0
    assert data['dc_plant']['ros__parameters']['mode'] == 'lockstep'


NODE_CLASSES = {'dc_plant': PlantNode, 'dc_controller': ControllerNode,
                'dc_designer': DesignerNode}


@pytest.mark.parametrize('node_name', sorted(NODES))
def test_every_parameter_is_declared_and_accepted(node_name, tmp_path, monkeypatch):
    monkeypatch.setenv('ROS_HOME', str(tmp_path))  # the designer's default output_dir
    expected = yaml.safe_load(open(PARAMS_FILE))[node_name]['ros__parameters']
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', PARAMS_FILE], context=context,
               domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = None
    try:
        try:
            node = NODE_CLASSES[node_name](context=context)
        except ParameterError as error:
            pytest.fail('%s refused the parameter file: %s' % (node_name, error))
        assert node.get_name() == node_name
        for name, value in expected.items():
            assert node.has_parameter(name), '%s does not declare %s' % (node_name, name)
            actual = node.get_parameter(name).value
            if isinstance(value, list):
                assert list(actual) == value, name
            else:
                assert actual == value, name
    finally:
        if node is not None:
            node.destroy_node()
        context.try_shutdown()
    if node_name == 'dc_designer':
        assert os.path.isdir(os.path.join(str(tmp_path), 'dc_designer'))


ROBOT_LAUNCH = os.path.join(PACKAGE_DIR, 'launch', 'robot.launch.py')
ROBOT_PARAMS = os.path.join(PACKAGE_DIR, 'config', 'robot.params.yaml')
ROBOT_NODES = {'dc_bridge': ('dc_controller', 'bridge'),
               'dc_controller': ('dc_controller', 'controller'),
               'dc_designer': ('dc_designer', 'designer')}


def test_robot_launch_names_existing_executables_and_keeps_discovery_local():
    tree = ast.parse(open(ROBOT_LAUNCH).read(), ROBOT_LAUNCH)
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)]
    seen = {}
    for call in (call for call in calls if call_name(call) == 'Node'):
        args = keywords(call)
        assert args['executable'] in entry_points(args['package'])
        assert ast.unparse(args['parameters'].elts[0]) == 'params_file'
        seen[args['name']] = (args['package'], args['executable'])
    assert seen == ROBOT_NODES
    (setting,) = [call for call in calls if call_name(call) == 'SetEnvironmentVariable']
    assert ast.literal_eval(setting.args[0]) == 'ROS_AUTOMATIC_DISCOVERY_RANGE'
    assert keywords(setting.args[1])['default_value'] == 'LOCALHOST'
    params = yaml.safe_load(open(ROBOT_PARAMS))
    assert set(params) == set(ROBOT_NODES)
    bridge = params['dc_bridge']['ros__parameters']
    controller = params['dc_controller']['ros__parameters']
    assert controller['n_x'] == len(bridge['joints']) * len(bridge['fields'])
    assert controller['n_u'] == len(bridge['command_joints'])


@pytest.mark.parametrize('node_name', sorted(ROBOT_NODES))
def test_the_robot_template_is_declared_and_accepted(node_name, tmp_path, monkeypatch):
    from dc_controller.bridge_node import BridgeNode
    monkeypatch.setenv('ROS_HOME', str(tmp_path))
    expected = yaml.safe_load(open(ROBOT_PARAMS))[node_name]['ros__parameters']
    classes = {'dc_bridge': BridgeNode, 'dc_controller': ControllerNode,
               'dc_designer': DesignerNode}
    context = Context()
    rclpy.init(args=['--ros-args', '--params-file', ROBOT_PARAMS], context=context,
               domain_id=int(os.environ['ROS_DOMAIN_ID']))
    node = None
    try:
        try:
            node = classes[node_name](context=context)
        except ParameterError as error:
            pytest.fail('%s refused the robot template: %s' % (node_name, error))
        for name, value in expected.items():
            assert node.get_parameter(name).value == value or \
                list(node.get_parameter(name).value) == list(value), name
        if node_name == 'dc_bridge':
            assert (node.config.n_x, node.config.n_u) == (4, 2)
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.shutdown(context=context)


def test_lifecycle_launch_brings_the_managed_nodes_up_in_order():
    path = os.path.join(PACKAGE_DIR, 'launch', 'lifecycle.launch.py')
    tree = ast.parse(open(path).read(), path)
    calls = [node for node in ast.walk(tree) if isinstance(node, ast.Call)]
    managed = {}
    for call in calls:
        if call_name(call) == 'LifecycleNode':
            args = keywords(call)
            assert args['executable'] in entry_points(args['package']), args
            managed[args['name']] = (args['package'], args['executable'])
    assert managed == {'dc_controller': ('dc_controller', 'controller_lifecycle'),
                       'dc_designer': ('dc_designer', 'designer_lifecycle')}
    plain = [keywords(call) for call in calls if call_name(call) == 'Node']
    assert [(args['package'], args['executable']) for args in plain] == [('dc_plant', 'plant')]
    # The chain: configure controller; on its configure configure the designer; on the
    # designer's activate the controller; on the controller's activate the designer.
    chain = [tuple(ast.unparse(arg) for arg in call.args[:3]) + (ast.unparse(call.args[3]),)
             for call in calls if call_name(call) == '_when_transitioned']
    assert chain == [
        ('controller', "'configuring'", "'inactive'",
         '_change(designer, Transition.TRANSITION_CONFIGURE)'),
        ('designer', "'configuring'", "'inactive'",
         '_change(controller, Transition.TRANSITION_ACTIVATE)'),
        ('controller', "'activating'", "'active'",
         '_change(designer, Transition.TRANSITION_ACTIVATE)')]
    environment = [call for call in calls if call_name(call) == 'SetEnvironmentVariable']
    assert [ast.literal_eval(call.args[0]) for call in environment] == \
        ['ROS_AUTOMATIC_DISCOVERY_RANGE']
