"""
Run the live loop's nodes as separate processes: start them in order, watch, stop them.

This module starts no node of its own: it starts the installed ``plant``, ``controller``
and ``designer`` executables with a parameters file each, in an environment confined to
this machine (``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``) with a ROS domain id that this
process holds (:func:`dc_common.ros_env.allocate_domain_id`), captures their output to log
files and stops them cleanly (SIGINT, then SIGTERM, then SIGKILL, each wait bounded).
:func:`start_loop` is the one start-up order of the loop, for the live demo, the benchmark,
the soak and the system tests.
"""

from dataclasses import dataclass
import json
import os
import shutil
import signal
import subprocess
import sys
import time

from dc_common.contract import BRIDGE_NODE, CONTROLLER_NODE, DESIGNER_NODE, PLANT_NODE
from dc_common.parameters import COMMON_PARAMETERS
from dc_common.ros_env import allocate_domain_id, confine_to_localhost
import numpy as np

# role -> (package, executable, node name)
NODES = {
    'plant': ('dc_plant', 'plant', PLANT_NODE),
    'controller': ('dc_controller', 'controller', CONTROLLER_NODE),
    'designer': ('dc_designer', 'designer', DESIGNER_NODE),
}
# In front of a ros2_control robot (a plant with interface: ros2_control), the loop's state.
BRIDGE_NODES = {'bridge': ('dc_controller', 'bridge', BRIDGE_NODE)}
# The managed (lifecycle) variants: the same nodes, brought up by transitions.
MANAGED_NODES = {
    'controller_lifecycle': ('dc_controller', 'controller_lifecycle', CONTROLLER_NODE),
    'designer_lifecycle': ('dc_designer', 'designer_lifecycle', DESIGNER_NODE),
}
PACKAGES = ('dc_common', 'dc_plant', 'dc_controller', 'dc_designer')
# After the designer and the controller are up, a margin before the plant starts. The plant
# itself waits for the matches its peers report; the margin is for a watcher's readers (an
# observer, a probe), which report nothing.
PEER_SETTLE_S = 1.0


def find_install_root(env=None):
    """
    Return the colcon install directory that holds this project's packages.

    Looks for the ``dc_designer`` prefix on ``AMENT_PREFIX_PATH`` (set by ``source
    ros_ws/install/setup.bash``), then next to this installed module.

    Raises
    ------
    FileNotFoundError
        No install directory with every package of :data:`PACKAGES` was found.

    """
    env = os.environ if env is None else env
    candidates = [os.path.dirname(prefix.rstrip('/'))
                  for prefix in env.get('AMENT_PREFIX_PATH', '').split(os.pathsep)
                  if os.path.basename(prefix.rstrip('/')) == 'dc_designer']
    # <install>/dc_designer/lib/pythonX.Y/site-packages/dc_designer/harness/processes.py
    here = os.path.abspath(__file__)
    candidates.append(os.path.abspath(os.path.join(here, *(['..'] * 7))))
    for root in candidates:
        if all(os.path.isdir(os.path.join(root, package)) for package in PACKAGES):
            return root
    raise FileNotFoundError('no colcon install with %s found (looked in %s); run `make build` '
                            'and `source ros_ws/install/setup.bash`'
                            % (', '.join(PACKAGES), ', '.join(candidates)))


def node_entry(role):
    """Return ``(package, executable, node name)`` of a role of any of the node tables."""
    for table in (NODES, MANAGED_NODES, BRIDGE_NODES):
        if role in table:
            return table[role]
    raise KeyError('no node role %r' % (role,))


def executable_path(role, install_root):
    """
    Return the installed executable of a node role (the tables of :func:`node_entry`).

    Raises
    ------
    FileNotFoundError
        The executable is not installed.

    """
    package, executable, _ = node_entry(role)
    path = os.path.join(install_root, package, 'lib', package, executable)
    if not os.path.isfile(path):
        raise FileNotFoundError('%s is not installed at %s; run `make build`' % (role, path))
    return path


def loop_environment(install_root, base=None, domain_id=None):
    """
    Return the environment for the node processes of one loop.

    Parameters
    ----------
    install_root : str
        The colcon install directory; its package prefixes and Python paths are added to
        ``AMENT_PREFIX_PATH`` and ``PYTHONPATH`` if the caller had not sourced it.
    base : dict, optional
        Environment to start from (default ``os.environ``); not modified.
    domain_id : int, optional
        ROS domain id; by default a fresh one is allocated and held by this process, so
        that every loop started has a domain of its own.

    """
    env = dict(os.environ if base is None else base)
    confine_to_localhost(env)
    env['ROS_DOMAIN_ID'] = str(allocate_domain_id() if domain_id is None else domain_id)
    python_dir = 'python%d.%d' % sys.version_info[:2]
    for variable, paths in (
            ('AMENT_PREFIX_PATH', [os.path.join(install_root, p) for p in PACKAGES]),
            ('PYTHONPATH', [os.path.join(install_root, p, 'lib', python_dir, 'site-packages')
                            for p in PACKAGES])):
        present = [item for item in env.get(variable, '').split(os.pathsep) if item]
        missing = [path for path in paths if path not in present]
        env[variable] = os.pathsep.join(missing + present)
    env['PYTHONUNBUFFERED'] = '1'  # log lines reach the log file as they are written
    env.setdefault('RCUTILS_COLORIZED_OUTPUT', '0')
    return env


INTEGER_ARRAY_PARAMETERS = tuple(spec.name for spec in COMMON_PARAMETERS
                                 if spec.kind == 'integer_array')


def params_file_text(node_name, params):
    """Return a ROS 2 parameters file (YAML) setting ``params`` of node ``node_name``."""
    lines = ['%s:' % node_name, '  ros__parameters:']
    for name, value in params.items():
        if isinstance(value, np.ndarray):
            value = value.reshape(-1).tolist()
        is_list = isinstance(value, (list, tuple))
        if is_list and not all(isinstance(item, str) for item in value):
            # Every element a float, so that ROS reads a double array; the integer arrays
            # (CPU indices) stay integers, and lists of names (the bridge's joints) strings.
            kind = int if name in INTEGER_ARRAY_PARAMETERS else float
            value = [kind(item) for item in value]
        lines.append('    %s: %s' % (name, json.dumps(value)))
    return '\n'.join(lines) + '\n'


@dataclass
class StopReport:
    """How one node process ended: ``how`` is the signal that ended it, or ``'exited'``."""

    role: str
    pid: int
    returncode: int
    how: str

    def __str__(self):
        """Return e.g. ``plant (pid 123): exit code 0 after SIGINT``."""
        return '%s (pid %d): exit code %s %s' % (
            self.role, self.pid, self.returncode,
            'on its own before the stop' if self.how == 'exited' else 'after %s' % self.how)


class NodeProcess:
    """
    One node running as a child process, its output captured in ``log_path``.

    Parameters
    ----------
    role : str
        ``plant``, ``controller`` or ``designer``.
    argv : list of str
        Command line.
    env : dict
        Its environment.
    log_path : str
        File that receives its stdout and stderr.

    """

    def __init__(self, role, argv, env, log_path):
        self.role = role
        self.argv = list(argv)
        self.env = env
        self.log_path = log_path
        self.process = None
        self.report = None

    def start(self):
        """Start the process; return ``self``."""
        argv = self.argv
        setpriv = shutil.which('setpriv')
        if setpriv:
            # The node gets SIGTERM should this process die without stopping it.
            argv = [setpriv, '--pdeathsig', 'TERM'] + argv
        with open(self.log_path, 'wb') as log:
            # A session of its own: a Ctrl-C at the terminal reaches only the parent, which
            # stops the nodes in order (stop_all) and reports how each one ended.
            self.process = subprocess.Popen(argv, env=self.env, stdin=subprocess.DEVNULL,
                                            stdout=log, stderr=subprocess.STDOUT,
                                            start_new_session=True)
        return self

    @property
    def pid(self):
        """Return the process id."""
        return self.process.pid

    def poll(self):
        """Return the exit code, or ``None`` while it runs."""
        return self.process.poll()

    def signal(self, signum):
        """Send ``signum`` if the process still runs."""
        if self.process.poll() is None:
            self.process.send_signal(signum)

    def wait(self, timeout_s):
        """Wait up to ``timeout_s`` for the exit; return the exit code or ``None``."""
        try:
            return self.process.wait(timeout=max(timeout_s, 0.0))
        except subprocess.TimeoutExpired:
            return None

    def log_text(self, max_chars=None):
        """Return the captured output (its last ``max_chars`` characters if given)."""
        try:
            with open(self.log_path, 'rb') as log:
                text = log.read().decode('utf-8', 'replace')
        except OSError as error:
            return '(no log: %s)' % error
        if max_chars is not None and len(text) > max_chars:
            text = '...' + text[-max_chars:]
        return text


def start_node(role, params, env, log_dir, install_root, python=None):
    """
    Start one node of the loop with ``params`` (written to ``log_dir/<role>.yaml``).

    Parameters
    ----------
    role : str
        ``plant``, ``controller`` or ``designer``.
    params : dict
        Parameter name -> value (arrays flat row-major).
    env : dict
        Environment (see :func:`loop_environment`).
    log_dir : str
        Directory for the parameters file and the log ``<role>.log``.
    install_root : str
        The colcon install directory.
    python : str, optional
        Interpreter (default: this one, i.e. the project's venv).

    Returns
    -------
    NodeProcess
        The started process.

    """
    node_name = node_entry(role)[2]
    os.makedirs(log_dir, exist_ok=True)
    params_path = os.path.join(log_dir, '%s.yaml' % role)
    with open(params_path, 'w') as handle:
        handle.write(params_file_text(node_name, params))
    argv = [python or sys.executable, executable_path(role, install_root),
            '--ros-args', '--params-file', params_path]
    return NodeProcess(role, argv, env, os.path.join(log_dir, '%s.log' % role)).start()


def stop_all(processes, timeout_s=10.0):
    """
    Stop the processes: SIGINT to all, then SIGTERM, then SIGKILL to those still running.

    Each stage waits at most ``timeout_s / 2`` (SIGKILL: 2 s more).

    Returns
    -------
    list of StopReport
        One per process, in order.

    """
    how = {}
    for node in processes:
        if node.poll() is not None:
            how[node.role] = 'exited'
        else:
            how[node.role] = 'SIGINT'
            node.signal(signal.SIGINT)
    for signum, name, wait_s in ((None, 'SIGINT', timeout_s / 2),
                                 (signal.SIGTERM, 'SIGTERM', timeout_s / 2),
                                 (signal.SIGKILL, 'SIGKILL', 2.0)):
        running = [node for node in processes if node.poll() is None]
        if not running:
            break
        for node in running:
            if signum is not None:
                node.signal(signum)
                how[node.role] = name
        deadline = time.monotonic() + wait_s
        for node in running:
            node.wait(deadline - time.monotonic())
    reports = []
    for node in processes:
        node.report = StopReport(node.role, node.pid, node.poll(), how[node.role])
        reports.append(node.report)
    return reports


def read_environ(pid):
    """Return the environment of a live process of this user from ``/proc/<pid>/environ``."""
    with open('/proc/%d/environ' % pid, 'rb') as handle:
        raw = handle.read()
    pairs = (item.split(b'=', 1) for item in raw.split(b'\0') if b'=' in item)
    return {key.decode(): value.decode('utf-8', 'replace') for key, value in pairs}


def _children_map():
    """Return ``{parent pid: [child pids]}`` of the live processes (``/proc/*/stat``)."""
    children = {}
    for entry in os.listdir('/proc'):
        if entry.isdigit():
            try:
                with open('/proc/%s/stat' % entry) as handle:
                    parent = int(handle.read().rsplit(')', 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
            children.setdefault(parent, []).append(int(entry))
    return children


def children(pid):
    """Return the pids of the live children of ``pid``."""
    return list(_children_map().get(pid, []))


def descendants(pid):
    """Return the pids of the live descendants of ``pid``."""
    tree = _children_map()
    found, todo = [], [pid]
    while todo:
        for child in tree.get(todo.pop(), []):
            found.append(child)
            todo.append(child)
    return found


def rss_mb(pid):
    """Return the resident memory of ``pid`` in MB (``None`` if it is gone)."""
    try:
        with open('/proc/%d/status' % pid) as handle:
            for line in handle:
                if line.startswith('VmRSS:'):
                    return int(line.split()[1]) / 1024.0
    except OSError:
        return None
    return None


class LoopStartError(RuntimeError):
    """A node process died, or did not come up in time, while the loop started."""


def wait_alive(predicate, processes, timeout_s, what, poll_s=0.02):
    """
    Wait until ``predicate()`` holds, while every process in ``processes`` runs.

    Raises
    ------
    LoopStartError
        A process exited (its log tail in the message), or ``timeout_s`` passed.

    """
    deadline = time.monotonic() + timeout_s
    while not predicate():
        for process in processes:
            code = process.poll()
            if code is not None:
                raise LoopStartError('the %s process exited with code %d while waiting for '
                                     '%s; its log (%s) ends:\n%s'
                                     % (process.role, code, what, process.log_path,
                                        process.log_text(max_chars=3000)))
        if time.monotonic() >= deadline:
            raise LoopStartError('%s did not happen within %g s' % (what, timeout_s))
        time.sleep(poll_s)


def start_loop(params, env, log_dir, install_root, peers_ready, timeout_s=60.0,
               settle_s=PEER_SETTLE_S, designer_last=None, started=None):
    """
    Start the loop's nodes in the one order that loses no step; return them by role.

    The designer (when ``params`` has one), the controller and the bridge (when it has one:
    the plant is then a ros2_control robot, which waits for the bridge) first; once
    ``peers_ready()`` holds (an observer sees their endpoints, or a reader of this process
    matched the controller's writer), ``settle_s`` for the matches the graph cannot show,
    then the plant, which waits for its own peers before its first step.

    ``designer_last`` (a predicate) reverses it for a watcher that must see every state
    from step 0: the controller, then the plant (which waits for the designer with
    ``wait_for_designer``), then, once ``designer_last()`` holds, the designer.

    ``started``, if given, is the dict the processes are entered in as they start, so a
    caller can stop them after a failed start.

    Returns
    -------
    dict
        Role to :class:`NodeProcess`, in the order started.

    Raises
    ------
    LoopStartError
        A node died or the peers did not come up within ``timeout_s``.

    """
    started = {} if started is None else started

    def start(role):
        started[role] = start_node(role, params[role], env, log_dir, install_root)

    if designer_last is None:
        for role in ('designer', 'controller', 'bridge'):
            if role in params:
                start(role)
        wait_alive(peers_ready, list(started.values()), timeout_s,
                   'the designer and the controller to come up')
        time.sleep(settle_s)
        start('plant')
        return started
    start('controller')
    start('plant')
    wait_alive(peers_ready, list(started.values()), timeout_s,
               'the controller and the plant to come up')
    wait_alive(designer_last, list(started.values()), timeout_s, 'the watcher to be ready')
    time.sleep(settle_s)
    start('designer')
    return started
