"""
``bench``: how fast the redesign and the live loop are, measured in one run.

Usage::

    ros2 run dc_designer bench [--json FILE] [--quick] [--no-loop] [--steps N]
                               [--executor {single,events}] [--log-dir DIR] [--no-pin]

Measures, and prints as a table (progress goes to stderr):

- the redesign (statistics + vertices + hull + SDP + certificate, i.e.
  :func:`dc_designer.core.full_design.design_from_data`) of the DC design (``gamma = 10``)
  on a feasible 500-sample data set of the paper example, with the default backend (Clarabel called
  directly) and with a fresh cvxpy problem each time (``backend='cvxpy'``, the baseline),
  their median, p90 and ratio ``speedup_vs_cvxpy``;
- the lockstep loop with plant and controller in separate processes (the installed
  executables, ``executor`` parameter ``'events'``, and ``'single'`` as the baseline): loop
  rate over the steady part and step latency (``x_k`` on ``/dc/state`` to the ``u_k`` with
  the same stamp on ``/dc/input``, both subscribed here; see Timing), then the same with the
  designer running, idle first, then with ``/dc_designer/redesign`` called back to back;
  by default with plant and controller pinned to the last CPU and the designer, its solver
  and this process to the others (``cpu_affinity``, :mod:`dc_common.affinity`), and the same
  pair again unpinned for comparison;
- the acceptance test at the node's defaults (300 rollouts of 1000 steps):
  :func:`dc_designer.harness.acceptance_timing.measure_acceptance`, one batch of rollouts,
  a whole test, and the worst case (six batches) against its 1 s target;
- closed-loop rollouts of the MuJoCo cart-pole (:func:`measure_rollouts`): ``trials``
  closed loops of ``steps`` control steps in one :func:`dc_plant.model.simulation.
  simulate_closed_loop` call (one batched ``mujoco.rollout`` per control step), on one
  thread and on every allowed CPU, beside the paper example's vectorised model in the same
  run;
- scaling rows: redesign time against the number of samples and against the state dimension
  (synthetic vertices, :func:`dc_designer.core.design.design_from_vertices`), both backends where
  cvxpy fits in :data:`CVXPY_BUDGET_S`.

Timing: for each message this process's subscriptions see, three clocks are kept: the
publication time (``source_timestamp`` of the DDS sample, taken by the plant or the controller
when it published), the arrival in this process's DDS reader (``received_timestamp``) and the
``time.perf_counter_ns`` of this process's callback. Loop rate and step latency are given by
the publication times: ``u_k`` published minus ``x_k`` published is the time ``x_k`` took to
reach the controller plus the controller's work, the step latency, and it does not depend on
this observer. This process is a third Python process on the loop's cores; when it falls
behind (``bench_lag_ms``: callback minus reception time), its arrival times are when it got
to the messages, not when the loop sent them, and the arrival-based figures (``*_reception``,
``*_callback``, reported too) become meaningless (negative or hundreds of milliseconds).

The speed targets (:data:`TARGETS`) are reported with the measurements (``targets`` in the
JSON); they are goals for the implementation, not assertions: the exit status is 0 whether
they are met or not, and 1 only if a measurement could not be made.
"""

import argparse
import dataclasses
import json
import os
import struct
import sys
import tempfile
import threading
import time

from dc_common.affinity import allowed_cpus, pin_process
from dc_common.contract import INPUT_TOPIC, REDESIGN_SERVICE, STATE_TOPIC
from dc_common.parameters import EXECUTORS
from dc_common.ros_env import confine_to_localhost, isolated_ros_env
from dc_designer.core.certificate import lyapunov_margins
from dc_designer.core.design import design_from_vertices
from dc_designer.core.full_design import design_from_data, DesignConfig
from dc_designer.core.identification import cautious_gain
from dc_designer.core.moments import data_statistics
from dc_designer.harness.acceptance_timing import measure_acceptance
from dc_designer.harness.processes import (find_install_root, LoopStartError, start_loop,
                                           stop_all)
from dc_designer.recording.bags import dataset_from_bag, JOINT_STATE, write_bag
from dc_designer.recording.datafiles import save_json
from dc_plant.model.models import make_model
from dc_plant.model.mujoco_plant import MujocoPlant
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import rclpy
from rclpy.context import Context
from rclpy.executors import SingleThreadedExecutor
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.signals import SignalHandlerOptions
from rosbags.rosbag2 import Reader
from rosbags.typesys import get_typestore, Stores
from sensor_msgs.msg import JointState
from std_srvs.srv import Trigger

# The feasible data set: the paper example with x, u ~ N(0, DATASET_SCALE^2 I), 500 samples.
DATASET_SEED = 14  # 40 hull vertices, strictly feasible (asserted at every run)
DATASET_SCALE = 0.096
DATASET_SAMPLES = 500
VERTEX_RANGE = (35, 45)
GAMMA = 10.0
# Strict feasibility witness: the vertex LMIs hold with a positive margin at (c Sigma, c L).
SLATER_SCALE = 1.1
STABLE_GAIN = (-0.1, -1.0)  # a conservative gain for the controller of the loop runs
# The loop's plant: the paper example's linearisation at the origin, on which STABLE_GAIN
# is stable (closed-loop spectral radius 0.972), so no run ends in a divergence whatever its
# length. The designer still designs for the paper example: ~40 vertices, a full solve.
LOOP_PLANT = {'model': 'linear', 'linear.A': [0.98, 0.1, 0.0, 0.95], 'linear.B': [0.0, 0.1]}

REPEATS = 30
QUICK_REPEATS = 5
ACCEPTANCE_REPEATS = 10
CVXPY_QUICK_REPEATS = 3
SCALING_REPEATS = 5
QUICK_SCALING_REPEATS = 2
CVXPY_BUDGET_S = 60.0
SCALING_SAMPLES = (500, 5000, 50000)
QUICK_SCALING_SAMPLES = (500, 5000)
SCALING_STATE_DIMS = (2, 6, 12)
QUICK_SCALING_STATE_DIMS = (2, 6)
SCALING_VERTICES = 40
LEARNED_PAIRS = 2000
# The live loop's divergence bound (tests/test_learned_loop.py): resets every few hundred steps.
LEARNED_BOUND = 4.0
LEARNED_REPEATS = 20
BAG_PAIRS = 100_000
QUICK_BAG_PAIRS = 5_000
BAG_REPEATS = 7
# The engine's rollouts: 1000 closed loops of 500 control steps of the shipped cart-pole
# (4 MuJoCo steps of 0.01 s each), under its cautious gain, the model's noise.
ROLLOUT_MODEL = 'mujoco_cartpole'
ROLLOUT_TRIALS = 1000
ROLLOUT_STEPS = 500
QUICK_ROLLOUT_TRIALS = 100
QUICK_ROLLOUT_STEPS = 100
ROLLOUT_REPEATS = 3
ROLLOUT_SEED = 2024

LOOP_STEPS = 20000
QUICK_LOOP_STEPS = 6000
START_TIMEOUT_S = 60.0
STALL_TIMEOUT_S = 10.0
DISCOVERY_SETTLE_S = 1.0
BENCH_QUEUE_DEPTH = 100_000
REDESIGN_TIMEOUT_S = 60.0
# With the designer the plant may step past ``steps`` (up to this many times) until a redesign
# has finished and this process has seen MIN_STEPS_DURING_REDESIGN steps since the first one
# began: on a loaded machine the first call can start after the loop's second half is over,
# and the figures during redesign need steps inside a redesign.
DESIGNER_STEP_BUDGET = 10
MIN_STEPS_DURING_REDESIGN = 200
PLANT_DT_NS = 100_000_000  # the plant's default dt (0.1 s): x_k is stamped k * dt

TARGETS = {
    # name: (JSON key, comparison, bound, description)
    'redesign_median_ms': ('redesign_ms_median', '<=', 15.0, 'redesign median <= 15 ms'),
    'speedup_vs_cvxpy': ('speedup_vs_cvxpy', '>=', 8.0, 'speedup vs cvxpy >= 8'),
    'loop_hz': ('loop_hz', '>=', 1000.0, 'loop >= 1000 Hz'),
    'loop_p99_ms': ('loop_p99_ms', '<=', 2.0, 'loop p99 <= 2 ms'),
    'loop_p99_during_redesign': ('loop_p99_ms_during_redesign', '<=', 1.2,
                                 'p99 during redesign <= 1.2 x p99'),
    'learned_redesign_median_ms': ('learned_redesign_ms_median', '<=', 30.0,
                                   'learned redesign (2000 pairs: fit, selection, bootstrap, '
                                   'hull, DC SDP, certificate) median <= 30 ms'),
    'bag_design_100k_ms': ('bag_design_ms_median', '<=', 2000.0,
                           'design BAG, 100,000 pairs (read, pair, DC design) <= 2 s'),
    'rollout_cartpole_ms': ('rollout_cartpole_ms_median', '<=', 3000.0,
                            'MuJoCo cart-pole, 1000 closed loops x 500 steps, every CPU, '
                            '<= 3 s'),
    'acceptance_test_worst_case': ('acceptance_worst_case_ms', '<=', 1000.0,
                                   'acceptance test (300 x 1000, incumbent + 4 steps + fresh '
                                   'validation) <= 1 s'),
}


def cpu_plan(pin):
    """
    Return how the loop's processes are pinned: ``None``, or ``{'loop': [...], 'rest': [...]}``.

    With ``pin`` and at least two CPUs available, plant and controller (which take turns in
    lockstep, so one CPU serves both) get the last CPU, and the designer, its solver and
    this process the others (the ``cpu_affinity`` parameter, :mod:`dc_common.affinity`).
    """
    cpus = allowed_cpus()
    if not pin or len(cpus) < 2:
        return None
    return {'loop': cpus[-1:], 'rest': cpus[:-1]}


class BenchError(RuntimeError):
    """A measurement could not be made, or its premise (e.g. a feasible data set) fails."""


class DiscoveryError(BenchError):
    """This process saw too little of the loop: discovery matched it too late."""


def progress(message):
    """Write one progress line to stderr."""
    sys.stderr.write('[bench] %s\n' % message)
    sys.stderr.flush()


# -- statistics -------------------------------------------------------------------------------

def summary(values_ms):
    """
    Return ``n``, ``median``, ``p90``, ``p99``, ``min`` and ``max`` of a list of times (ms).

    An empty list gives ``n = 0`` and ``None`` for the rest.
    """
    values = np.asarray(values_ms, dtype=float)
    if values.size == 0:
        return {'n': 0, 'median': None, 'p90': None, 'p99': None, 'min': None, 'max': None}
    return {'n': int(values.size), 'median': float(np.median(values)),
            'p90': float(np.percentile(values, 90)), 'p99': float(np.percentile(values, 99)),
            'min': float(values.min()), 'max': float(values.max())}


def time_calls(function, repeats):
    """Call ``function()`` ``repeats`` times; return the wall times in ms and the last result."""
    times, result = [], None
    for _ in range(repeats):
        start = time.perf_counter()
        result = function()
        times.append(1000.0 * (time.perf_counter() - start))
    return times, result


# -- the redesign -----------------------------------------------------------------------------

def paper_dataset(n_samples=DATASET_SAMPLES, seed=DATASET_SEED, scale=DATASET_SCALE):
    """
    Return ``X (n, 2)``, ``U (n, 1)`` of the paper example, i.i.d. ``N(0, scale^2)``.

    The rows ``[x_k, u_k]`` are drawn jointly, so a larger set extends a smaller one with
    the same seed (its first 500 rows are the benchmark data set).
    """
    rng = np.random.default_rng(seed)
    Z = rng.normal(0.0, scale, size=(int(n_samples), 3))
    return Z[:, :2].copy(), Z[:, 2:].copy()


def dc_config(backend='clarabel'):
    """Return the benchmarked design: DC, ``gamma = 10``, strict, paper variant."""
    return DesignConfig(formulation='dc', gamma=GAMMA, backend=backend)


def check_feasible_dataset(X, U, model, vertex_range=VERTEX_RANGE):
    """
    Check the premise of the redesign benchmark and describe the data set.

    The DC design must be optimal and certified on the whole hull, the hull must have
    ``vertex_range`` vertices, and the problem must be strictly feasible: the vertex LMIs
    hold with a positive margin at ``(c Sigma, K)``, ``c = SLATER_SCALE``, which (with
    ``W > 0``) is an interior point.

    Returns
    -------
    dict
        ``n_samples``, ``n_vertices``, ``status``, ``certified``, ``max_spectral_radius``,
        ``strict_margin`` (the smallest relative LMI margin at the scaled point).

    Raises
    ------
    BenchError
        A condition fails.

    """
    result = design_from_data(X, U, model, dc_config())
    info = {'n_samples': int(result.n_samples), 'n_vertices': int(result.n_vertices),
            'status': result.status, 'certified': bool(result.certified),
            'max_spectral_radius': result.max_spectral_radius, 'strict_margin': None}
    if not result.has_gain:
        raise BenchError('the benchmark data set is not feasible: status %s (%s)'
                         % (result.status, result.reason))
    low, high = vertex_range
    if not low <= result.n_vertices <= high:
        raise BenchError('the benchmark data set has %d hull vertices; expected %d to %d'
                         % (result.n_vertices, low, high))
    index = result.vertex_indices
    A, B = model.jacobians(np.asarray(X)[index], np.asarray(U)[index])
    _, _, V, W = dc_config().weights(model)
    margin = float(np.min(lyapunov_margins(result.K, SLATER_SCALE * result.Sigma, A, B, V, W)))
    info['strict_margin'] = margin
    if not margin > 0:
        raise BenchError('the benchmark data set is not strictly feasible: the vertex LMI '
                         'margin at %.2g Sigma is %.3g' % (SLATER_SCALE, margin))
    return info


def measure_redesign(repeats, cvxpy_repeats, model=None):
    """
    Benchmark the redesign on the feasible data set with both backends.

    Returns
    -------
    dict
        ``dataset`` (see :func:`check_feasible_dataset`), ``clarabel`` and ``cvxpy``
        (:func:`summary` of the times in ms plus ``status`` and ``phases_ms``, the median
        time of each phase of the design), and ``speedup_vs_cvxpy`` (ratio of the medians,
        cvxpy over the default backend).

    """
    model = make_model('paper_example') if model is None else model
    X, U = paper_dataset()
    dataset = check_feasible_dataset(X, U, model)
    progress('data set: %d samples, %d hull vertices, strictly feasible (margin %.3g)'
             % (dataset['n_samples'], dataset['n_vertices'], dataset['strict_margin']))
    out = {'dataset': dict(dataset, seed=DATASET_SEED, scale=DATASET_SCALE,
                           model='paper_example', formulation='dc', gamma=GAMMA)}
    for backend, count in (('clarabel', repeats), ('cvxpy', cvxpy_repeats)):
        progress('redesign, backend %s: %d runs' % (backend, count))
        phases = []

        def run(backend=backend):
            result = design_from_data(X, U, model, dc_config(backend))
            phases.append(result.timings)
            return result

        run()
        phases.clear()
        times, result = time_calls(run, count)
        keys = ('statistics_s', 'vertices_hull_s', 'build_s', 'solve_s')
        out[backend] = dict(summary(times), status=result.status,
                            iterations=result.solver.iterations,
                            phases_ms={key[:-2]: 1000.0 * float(np.median(
                                [getattr(phase, key) or 0.0 for phase in phases]))
                                for key in keys})
        progress('  median %.1f ms, p90 %.1f ms' % (out[backend]['median'],
                                                    out[backend]['p90']))
    out['speedup_vs_cvxpy'] = out['cvxpy']['median'] / out['clarabel']['median']
    return out


def learned_dataset(n_pairs=LEARNED_PAIRS, seed=DATASET_SEED, bound=LEARNED_BOUND):
    """
    Return ``X, U, X_next`` of the paper example as the live loop records them.

    The open loop ``u = v``, ``v ~ N(0, V)`` (the live loop's ``K0 = 0``) with process noise
    ``W``, from ``x = 0``, reset to ``x = 0`` when ``|x|_inf >= bound`` (the plant node's
    ``on_divergence: reset``): the pair before a reset has no successor (a NaN row). On
    such a record the cross-validation picks degree 3, whose hull search is the costly one.
    """
    model = make_model('paper_example')
    rng = np.random.default_rng([seed, 2])
    V_root, W_root = np.linalg.cholesky(model.V), np.linalg.cholesky(model.W)
    X, U = np.zeros((n_pairs, model.n_x)), np.zeros((n_pairs, model.n_u))
    X_next = np.full((n_pairs, model.n_x), np.nan)
    x = np.zeros(model.n_x)
    for t in range(n_pairs):
        X[t], U[t] = x, V_root @ rng.standard_normal(model.n_u)
        x = model.step(x[None], U[t][None], (W_root @ rng.standard_normal(model.n_x))[None])[0]
        if np.max(np.abs(x)) >= bound:
            x = np.zeros(model.n_x)
        else:
            X_next[t] = x
    return X, U, X_next


def measure_learned_redesign(repeats, n_pairs=LEARNED_PAIRS):
    """
    Time the redesign in learned mode beside the Jacobian redesign, on the same pairs.

    Learned: fit, degree selection by cross-validation, bootstrap refits, hull, strict DC
    SDP at ``gamma = 10`` and the certificate (the acceptance test apart), no equation of
    the plant used. Jacobians: the paper example's Jacobians at the same points.

    Returns
    -------
    dict
        ``n_pairs``, ``learned`` and ``jacobians`` (:func:`summary` of the times in ms,
        ``status``, ``n_points``, ``n_vertices``, ``phases_ms``; learned also ``fit_ms``,
        ``degree``, ``refits``), ``ratio`` (learned over jacobians, medians).

    """
    model = make_model('paper_example')
    X, U, X_next = learned_dataset(n_pairs)
    configs = {'learned': (None, DesignConfig(formulation='dc', gamma=GAMMA,
                                              vertices='learned', Q=model.Q, R=model.R,
                                              V=model.V)),
               'jacobians': (model, dc_config())}
    out = {'n_pairs': int(n_pairs)}
    for name, (design_model, config) in configs.items():
        progress('redesign, %s vertices, %d pairs: %d runs' % (name, n_pairs, repeats))
        results = []

        def run(design_model=design_model, config=config):
            result = design_from_data(X, U, design_model, config, X_next=X_next)
            results.append(result)
            return result

        run()
        results.clear()
        times, result = time_calls(run, repeats)
        keys = ('vertices_hull_s', 'build_s', 'solve_s')
        entry = dict(summary(times), status=result.status, n_points=int(result.n_points),
                     n_vertices=int(result.n_vertices),
                     phases_ms={key[:-2]: 1000.0 * float(np.median(
                         [getattr(r.timings, key) or 0.0 for r in results])) for key in keys})
        if result.learned_model is not None:
            entry.update(fit_ms=1000.0 * float(np.median(
                [r.learned_model['elapsed_s'] for r in results])),
                degree=result.learned_model['degree'], refits=result.learned_model['refits'])
        out[name] = entry
        progress('  median %.1f ms, p90 %.1f ms (%s, %d vertices)'
                 % (entry['median'], entry['p90'], entry['status'], entry['n_vertices']))
    out['ratio'] = out['learned']['median'] / out['jacobians']['median']
    return out


def measure_bag_design(repeats, n_pairs=BAG_PAIRS):
    """
    Time ``design BAG`` on an MCAP bag of ``n_pairs`` loop pairs, beside its floor.

    The bag is the designer's export (:func:`dc_designer.recording.bags.write_bag`) of a
    record of the paper example's open loop (:func:`learned_dataset`, resets included). The
    whole is read and deserialised (rosbags), paired (vectorised) and designed (DC, strict,
    ``gamma = 10``, Jacobian vertices), as the CLI does by default; the same pairs are also
    designed with ``relax: soft`` (the shipped designer's setting), timed apart. The floor,
    measured in the same run, is reading and deserialising the same messages with rosbags
    and nothing else.

    Returns
    -------
    dict
        ``n_pairs``, ``messages``, ``total``, ``read_pair``, ``design``, ``design_soft``,
        ``total_soft`` and ``floor`` (:func:`summary` of the times in ms), ``status``,
        ``status_soft``, ``pairs``, ``method`` and ``total_over_floor`` (medians).

    """
    model = make_model('paper_example')
    X, U, X_next = learned_dataset(n_pairs + 1)
    X, U, X_next = X[:n_pairs], U[:n_pairs], X_next[:n_pairs]
    stamps = np.arange(n_pairs, dtype=np.int64) * 10_000_000
    typestore = get_typestore(Stores.ROS2_JAZZY)
    with tempfile.TemporaryDirectory(prefix='dc_bench_bag_') as scratch:
        path = os.path.join(scratch, 'bag')
        progress('bag: writing %d pairs as MCAP' % n_pairs)
        written = write_bag(path, X, U, X_next, stamps, 10_000_000)
        read_pair, design, total, floor, soft, total_soft = [], [], [], [], [], []
        result = report = soft_result = None
        soft_config = dataclasses.replace(dc_config(), relax='soft')
        for run in range(repeats + 1):  # the first run warms the caches up, not counted
            started = time.perf_counter()
            data, report = dataset_from_bag(path, model.n_x, model.n_u)
            paired = time.perf_counter()
            result = design_from_data(data['X'], data['U'], model, dc_config(),
                                      X_next=data['X_next'])
            done = time.perf_counter()
            with Reader(path) as reader:
                for _, _, raw in reader.messages():
                    typestore.deserialize_cdr(raw, JOINT_STATE)
            floor_done = time.perf_counter()
            soft_result = design_from_data(data['X'], data['U'], model, soft_config,
                                           X_next=data['X_next'])
            soft_done = time.perf_counter()
            if run:
                read_pair.append(1000.0 * (paired - started))
                design.append(1000.0 * (done - paired))
                total.append(1000.0 * (done - started))
                floor.append(1000.0 * (floor_done - done))
                soft.append(1000.0 * (soft_done - floor_done))
                total_soft.append(read_pair[-1] + soft[-1])
    out = {'n_pairs': int(n_pairs), 'messages': written['states'] + written['inputs'],
           'total': summary(total), 'read_pair': summary(read_pair),
           'design': summary(design), 'floor': summary(floor), 'status': result.status,
           'design_soft': summary(soft), 'total_soft': summary(total_soft),
           'status_soft': soft_result.status, 'pairs': report.pairs, 'method': report.method}
    out['total_over_floor'] = out['total']['median'] / out['floor']['median']
    progress('  design BAG median %.0f ms (read and pair %.0f, design %.0f, %s); rosbags '
             'read alone %.0f ms; with relax soft %.0f ms (%s)'
             % (out['total']['median'], out['read_pair']['median'], out['design']['median'],
                out['status'], out['floor']['median'], out['total_soft']['median'],
                out['status_soft']))
    return out


def measure_rollouts(repeats, trials=ROLLOUT_TRIALS, steps=ROLLOUT_STEPS, seed=ROLLOUT_SEED):
    """
    Time ``trials`` closed loops of ``steps`` steps of the MuJoCo cart-pole and the paper example.

    Each is one :func:`~dc_plant.model.simulation.simulate_closed_loop` call from ``x0 = 0``
    with the model's noise and its cautious gain
    (:func:`dc_designer.core.identification.cautious_gain`; the paper example's published
    ``K0``), the batch stepped once per control step. The cart-pole runs on one thread
    and on every CPU this process may use (``threads``, :class:`~dc_plant.model.mujoco_plant.
    MujocoPlant`); both runs must give the same states bit for bit (``threads_agree``).
    Returns medians and the ratios to the paper example.
    """
    threads = max(1, len(allowed_cpus()))
    paper = make_model('paper_example')
    cases = {'paper_example': (paper, np.array([[-0.1, -1.0]]))}
    for count in sorted({1, threads}):
        plant = MujocoPlant(ROLLOUT_MODEL, threads=count)
        cases['%s_threads%d' % (ROLLOUT_MODEL, count)] = (plant, cautious_gain(plant))
    out = {'model': ROLLOUT_MODEL, 'trials': trials, 'steps': steps, 'seed': seed,
           'threads': threads, 'mujoco_steps_per_control_step': cases[
               '%s_threads1' % ROLLOUT_MODEL][0].substeps, 'cases': {}}
    states = {}
    for name, (model, K) in cases.items():
        progress('rollouts: %s, %d closed loops x %d steps' % (name, trials, steps))

        def run(model=model, K=K, name=name):
            result = simulate_closed_loop(model, K, steps, np.random.default_rng(seed),
                                          trials=trials)
            states[name] = result.X
            return result

        run()  # warm-up: the thread pool, first-call allocations
        times, result = time_calls(run, repeats)
        entry = summary(times)
        entry['stable_pct'] = float(100.0 * np.mean(result.stable))
        out['cases'][name] = entry
    one, many = ('%s_threads%d' % (ROLLOUT_MODEL, count) for count in (1, threads))
    out['threads_agree'] = bool(np.array_equal(states[one], states[many], equal_nan=True))
    paper_ms = out['cases']['paper_example']['median']
    out['cartpole_ms_one_thread'] = out['cases'][one]['median']
    out['cartpole_ms'] = out['cases'][many]['median']
    out['cartpole_over_paper_example'] = out['cartpole_ms'] / paper_ms
    out['thread_speedup'] = out['cartpole_ms_one_thread'] / out['cartpole_ms']
    return out


def synthetic_vertex_example(n_x, n_vertices=SCALING_VERTICES, seed=0):
    """
    Return a random stable linear-vertex example: ``A, B, stats, weights``.

    ``A_i = A0 + dA_i``, ``B_i = B0 + dB_i`` with ``A0`` random of spectral radius 0.8,
    ``n_u = max(1, n_x // 4)`` inputs and perturbations of 5 % of ``||A0||`` and ``||B0||``
    (spectral norm). ``stats`` are the moments of 500 samples of ``N(0, I)``; the weights
    ``(Q, R, V, W)`` are ``I, I, 0.05 I, 0.1 I``.
    """
    rng = np.random.default_rng(seed)
    n_u = max(1, n_x // 4)
    A0 = rng.normal(size=(n_x, n_x))
    A0 *= 0.8 / np.max(np.abs(np.linalg.eigvals(A0)))
    B0 = rng.normal(size=(n_x, n_u)) / np.sqrt(n_x)

    def perturbations(base, shape):
        delta = rng.normal(size=shape)
        norms = np.linalg.norm(delta, 2, axis=(1, 2))[:, None, None]
        return delta * (0.05 * np.linalg.norm(base, 2) / norms)

    A = A0 + perturbations(A0, (n_vertices, n_x, n_x))
    B = B0 + perturbations(B0, (n_vertices, n_x, n_u))
    stats = data_statistics(rng.normal(size=(500, n_x)), rng.normal(size=(500, n_u)))
    weights = (np.eye(n_x), np.eye(n_u), 0.05 * np.eye(n_u), 0.1 * np.eye(n_x))
    return A, B, stats, weights


def _scaling_backend(run, repeats, backend, budget_s, reference_ms=None):
    """
    Time ``run(backend)`` within ``budget_s``; return the row entries of one backend.

    One probe run first (it counts). cvxpy is skipped (``skipped`` says why) when
    ``reference_ms`` (the default backend's median; cvxpy is not faster) or the probe says
    ``repeats`` runs would exceed the budget; the default backend then runs fewer times.
    """
    if reference_ms is not None and reference_ms * repeats / 1000.0 > budget_s:
        return {'skipped': 'not run: %d runs would take > %.0f s (the default backend '
                           'alone needs %.1f s per run)' % (repeats, budget_s,
                                                            reference_ms / 1000.0)}
    probe, result = time_calls(lambda: run(backend), 1)
    if probe[0] * repeats / 1000.0 > budget_s:
        if backend == 'cvxpy':
            return {'skipped': 'one run took %.1f s, so %d runs would take > %.0f s'
                               % (probe[0] / 1000.0, repeats, budget_s),
                    'single_run_ms': probe[0], 'status': result.status}
        repeats = max(1, int(budget_s * 1000.0 / probe[0]))
    times, last = time_calls(lambda: run(backend), repeats - 1)
    result = result if last is None else last
    entry = summary(probe + times)
    entry['status'] = result.status
    return entry


def scaling_rows(samples=SCALING_SAMPLES, state_dims=SCALING_STATE_DIMS,
                 repeats=SCALING_REPEATS, budget_s=CVXPY_BUDGET_S, model=None):
    """
    Return the scaling rows: redesign time against samples and against state dimension.

    Each row has ``case`` (``'samples'`` or ``'state_dim'``), ``n_samples``, ``n_x``,
    ``n_u``, ``n_vertices``, ``clarabel`` and ``cvxpy`` (:func:`summary` plus ``status``,
    or ``skipped`` with the reason) and ``ratio`` (cvxpy median over clarabel median, or
    ``None``).
    """
    model = make_model('paper_example') if model is None else model
    rows = []
    for n_samples in samples:
        X, U = paper_dataset(n_samples)
        n_vertices = design_from_data(X, U, model, dc_config()).n_vertices
        rows.append({'case': 'samples', 'n_samples': int(n_samples), 'n_x': model.n_x,
                     'n_u': model.n_u, 'n_vertices': int(n_vertices),
                     'run': lambda backend, X=X, U=U: design_from_data(X, U, model,
                                                                       dc_config(backend))})
    for n_x in state_dims:
        A, B, stats, weights = synthetic_vertex_example(n_x)
        rows.append({'case': 'state_dim', 'n_samples': stats.n_samples, 'n_x': int(n_x),
                     'n_u': int(B.shape[2]), 'n_vertices': int(A.shape[0]),
                     'run': lambda backend, A=A, B=B, stats=stats, weights=weights:
                     design_from_vertices(A, B, stats, weights, dc_config(backend))})
    for row in rows:
        run = row.pop('run')
        progress('scaling: %s, n_samples %d, n_x %d, %d vertices'
                 % (row['case'], row['n_samples'], row['n_x'], row['n_vertices']))
        row['clarabel'] = _scaling_backend(run, repeats, 'clarabel', budget_s)
        row['cvxpy'] = _scaling_backend(run, repeats, 'cvxpy', budget_s,
                                        reference_ms=row['clarabel']['median'])
        fast, slow = row['clarabel'].get('median'), row['cvxpy'].get('median')
        row['ratio'] = slow / fast if fast and slow else None
    return rows


# -- the loop ---------------------------------------------------------------------------------

def cdr_stamp_ns(data):
    """
    Return the ``header.stamp`` of a serialised ``JointState`` as integer nanoseconds.

    The CDR encoding is a 4-byte encapsulation header (its second byte 1: little endian)
    followed by ``header.stamp.sec`` (int32) and ``.nanosec`` (uint32). Reading the stamp
    from the raw bytes spares this process the deserialisation, so that it keeps up with
    the loop it watches.
    """
    endian = '<' if data[1] & 1 else '>'
    sec, nanosec = struct.unpack_from(endian + 'iI', data, 4)
    return sec * 1_000_000_000 + nanosec


def loop_statistics(state_ns, input_ns, first_key=None, window_ns=None):
    """
    Return the loop rate and step latency from the times of the states and the inputs.

    Parameters
    ----------
    state_ns, input_ns : dict
        Stamp key -> time in ns (any one clock) of ``x_k`` and of ``u_k``.
    first_key : int, optional
        Stamps below it are the start-up, left out (default: none left out).
    window_ns : tuple of int, optional
        ``(start, end)``: only states whose time is in it count.

    Returns
    -------
    dict
        ``steps`` (states counted), ``hz`` (plant steps, by stamp, per second between the
        first and the last counted state, so a state this process missed still counts),
        ``latency`` (:func:`summary` in ms of ``input - state`` over the states answered)
        and ``unanswered`` (counted states without an input).

    """
    keys = sorted(key for key in state_ns if first_key is None or key >= first_key)
    if window_ns is not None:
        keys = [key for key in keys if window_ns[0] <= state_ns[key] <= window_ns[1]]
    latencies = [(input_ns[key] - state_ns[key]) / 1e6 for key in keys if key in input_ns]
    hz = None
    if len(keys) >= 2:
        span_ns = state_ns[keys[-1]] - state_ns[keys[0]]
        steps = (keys[-1] - keys[0]) / PLANT_DT_NS
        hz = steps / (span_ns / 1e9) if span_ns > 0 else None
    return {'steps': len(keys), 'hz': hz, 'latency': summary(latencies),
            'unanswered': len(keys) - len(latencies)}


def steady_start_key(state_ns, input_ns, warmup):
    """
    Return the stamp key where the steady part begins: ``warmup`` steps after the first.

    The first step is the first one this process saw both the state and the input of
    (discovery may hide the first messages of one topic from it).
    """
    paired = [key for key in state_ns if key in input_ns]
    if not paired:
        raise DiscoveryError('no step was seen with both its state and its input')
    return min(paired) + warmup * PLANT_DT_NS


class _Redesigner(threading.Thread):
    """Call ``/dc_designer/redesign`` back to back until told to stop."""

    def __init__(self, client, request_type):
        super().__init__(name='bench_redesign', daemon=True)
        self.client = client
        self.request_type = request_type
        self.go = threading.Event()
        self.stop = threading.Event()
        self.calls = []  # (round trip in ms, status or error)
        self.first_start_ns = None  # system clock (time.time_ns), like the DDS timestamps
        self.last_end_ns = None

    def run(self):
        self.go.wait()
        while not self.stop.is_set():
            done = threading.Event()
            start_wall, start = time.time_ns(), time.perf_counter_ns()
            future = self.client.call_async(self.request_type.Request())
            future.add_done_callback(lambda _: done.set())
            finished = done.wait(REDESIGN_TIMEOUT_S)
            round_trip_ms = (time.perf_counter_ns() - start) / 1e6
            if not finished:
                self.calls.append((round_trip_ms, 'timeout'))
                break
            try:
                status = json.loads(future.result().message).get('status', '?')
            except (ValueError, AttributeError) as error:
                status = 'unreadable response: %s' % error
            if self.first_start_ns is None:
                self.first_start_ns = start_wall
            self.last_end_ns = time.time_ns()
            self.calls.append((round_trip_ms, status))


class _LoopRun:
    """
    One measured run of the loop: the processes, this process's node and the three clocks.

    For each message the subscriptions here see (raw, so the stamp is read from the bytes),
    three times are kept per stamp key: ``'source'`` (publication time in the plant or the
    controller), ``'reception'`` (arrival in this process's DDS reader) and ``'callback'``
    (``perf_counter_ns`` when the callback ran).
    """

    def __init__(self, steps, context, domain_id):
        self.steps = steps
        self.warmup = max(200, steps // 10)
        self.last_key = steps * PLANT_DT_NS
        # With the designer: idle for the first half of the steady part, then redesigning.
        self.redesign_key = (self.warmup + (steps - self.warmup) // 2) * PLANT_DT_NS
        self.states = {'source': {}, 'reception': {}, 'callback': {}}
        self.inputs = {'source': {}, 'reception': {}, 'callback': {}}
        self.state_lag = {}  # callback (system clock) minus reception: how far behind
        self.newest = -1
        self.processes = {}
        self.redesigner = None
        self.context = context
        confine_to_localhost()
        rclpy.init(context=context, domain_id=domain_id,
                   signal_handler_options=SignalHandlerOptions.NO)
        self.node = rclpy.create_node('dc_bench', context=context)
        # Reliable and volatile as the contract says, but a deep queue: this process may
        # fall behind the loop for a while, and the reception times stay exact if nothing
        # is lost.
        qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=BENCH_QUEUE_DEPTH,
                         reliability=ReliabilityPolicy.RELIABLE,
                         durability=DurabilityPolicy.VOLATILE)
        self.state_subscription = self.node.create_subscription(
            JointState, STATE_TOPIC, self._on_state, qos, raw=True)
        self.input_subscription = self.node.create_subscription(
            JointState, INPUT_TOPIC, self._on_input, qos, raw=True)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._stop_spinning = threading.Event()
        self.spinner = threading.Thread(target=self._spin, name='bench_spin', daemon=True)
        self.spinner.start()

    def _record(self, table, data, info):
        key = cdr_stamp_ns(data)
        table['callback'][key] = time.perf_counter_ns()
        table['reception'][key] = info['received_timestamp']
        table['source'][key] = info['source_timestamp']
        return key

    def _on_state(self, data, info):
        key = self._record(self.states, data, info)
        self.state_lag[key] = time.time_ns() - info['received_timestamp']
        self.newest = key

    def _on_input(self, data, info):
        self._record(self.inputs, data, info)

    def _spin(self):
        while not self._stop_spinning.is_set() and self.context.ok():
            self.executor.spin_once(timeout_sec=0.05)

    def _peers_ready(self):
        """Tell whether the controller's writer matched here (and the designer serves)."""
        if self.input_subscription.get_publisher_count() < 1:
            return False
        return self.redesigner is None or self.redesigner.client.service_is_ready()

    def start(self, params, env, log_dir, install_root):
        """Start the designer (if any) and the controller, then the plant; wait for x_0."""
        if 'designer' in params:
            client = self.node.create_client(Trigger, REDESIGN_SERVICE)
            self.redesigner = _Redesigner(client, Trigger)
            self.redesigner.start()
        # The controller's writer must also have matched this process's reader, which can
        # take a discovery round after the reader matched it (on a slow machine, long
        # enough to miss every input of a run), hence the settling time before the plant
        # exists.
        try:
            start_loop(params, env, log_dir, install_root, self._peers_ready,
                       timeout_s=START_TIMEOUT_S, settle_s=DISCOVERY_SETTLE_S,
                       started=self.processes)
        except LoopStartError as error:
            raise BenchError(str(error)) from None
        self._wait(lambda: self.states['source'], START_TIMEOUT_S, 'the first state')

    def _wait(self, predicate, timeout_s, what):
        started = time.monotonic()
        while not predicate():
            for process in self.processes.values():
                if process.poll() is not None:
                    raise BenchError('%s exited with %s: %s' % (
                        process.role, process.poll(), process.log_text(2000)))
            if time.monotonic() - started > timeout_s:
                raise BenchError('no %s within %.0f s; plant log: %s' % (
                    what, timeout_s, self.processes['plant'].log_text(2000)))
            time.sleep(0.01)

    def _finished(self):
        """
        Return whether the measurement is complete.

        The plant reached ``steps``; with the designer, a redesign has also ended and
        :data:`MIN_STEPS_DURING_REDESIGN` states published since the first one began were seen.
        """
        if self.last_key not in self.states['source']:
            return False
        if self.redesigner is None:
            return True
        began = self.redesigner.first_start_ns
        if began is None or self.redesigner.last_end_ns is None:
            return False
        published = list(self.states['source'].values())
        return sum(1 for stamp in published if stamp >= began) >= MIN_STEPS_DURING_REDESIGN

    def run_to_end(self):
        """Wait until the plant published its last state (redesigning from half-way)."""
        last_count, last_change = 0, time.monotonic()
        while not self._finished():
            time.sleep(0.05)
            count = len(self.states['source'])
            if self.redesigner is not None and self.newest >= self.redesign_key:
                self.redesigner.go.set()
            if count != last_count:
                last_count, last_change = count, time.monotonic()
            elif time.monotonic() - last_change > STALL_TIMEOUT_S:
                raise BenchError('the loop stalled at %d of %d states; plant log: %s'
                                 % (count, self.steps + 1,
                                    self.processes['plant'].log_text(2000)))
        time.sleep(0.2)  # the last input
        if self.redesigner is not None:
            self.redesigner.stop.set()
            self.redesigner.go.set()
            self.redesigner.join(REDESIGN_TIMEOUT_S)

    def close(self):
        """Stop the processes and this process's node; return the stop reports."""
        reports = stop_all(list(self.processes.values())) if self.processes else []
        self._stop_spinning.set()
        self.spinner.join(10.0)
        if not self.spinner.is_alive():
            self.executor.shutdown(timeout_sec=2.0)
            self.node.destroy_node()
        self.context.try_shutdown()
        return reports

    def statistics(self, label, first_key, out, window_ns=None):
        """Add ``label`` and ``label_<clock>`` entries; the window is on the plant's clock."""
        keys = sorted(key for key in self.states['source'] if key >= first_key and (
            window_ns is None or window_ns[0] <= self.states['source'][key] <= window_ns[1]))
        for clock_name, suffix in (('source', ''), ('reception', '_reception'),
                                   ('callback', '_callback')):
            out[label + suffix] = loop_statistics(
                {key: self.states[clock_name][key] for key in keys}, self.inputs[clock_name])


def _loop_parameters(steps, with_designer, log_dir, node_executor, designer_executor, plan):
    """Return ``{role: parameters}`` of one measured run (see :func:`run_loop`)."""
    loop_cpus = {'cpu_affinity': list(plan['loop'])} if plan else {}
    rest_cpus = {'cpu_affinity': list(plan['rest'])} if plan else {}
    params = {
        'controller': {'K': list(STABLE_GAIN), 'seed': 1, 'executor': node_executor,
                       **loop_cpus},
        'plant': {**LOOP_PLANT, 'mode': 'lockstep', 'wait_for_designer': False,
                  'max_steps': int(steps) * (DESIGNER_STEP_BUDGET if with_designer else 1),
                  'seed': 0, 'executor': node_executor, **loop_cpus},
    }
    if with_designer:
        params['designer'] = {
            'model': 'paper_example', 'formulation': 'dc', 'gamma': GAMMA, 'relax': 'none',
            'min_samples': 20, 'persist_every': 0,
            'output_dir': os.path.join(log_dir, 'designer_output'),
            'executor': designer_executor or node_executor, **rest_cpus}
    return params


def run_loop(steps, with_designer, log_dir, install_root=None, node_executor='events',
             designer_executor=None, plan=None):
    """
    Run plant and controller (and the designer) as processes; time the loop from here.

    The plant runs in lockstep with ``max_steps = steps`` and ``wait_for_designer`` false,
    the controller with :data:`STABLE_GAIN`; with the designer the plant steps on past
    ``steps`` (at most :data:`DESIGNER_STEP_BUDGET` times as many) until a redesign has
    finished and :data:`MIN_STEPS_DURING_REDESIGN` steps fell inside the redesigns, so the
    figures during redesign always have steps to measure. A node of this
    process (private rclpy context, fresh domain id, a SingleThreadedExecutor looped in a
    thread) subscribes
    ``/dc/state`` and ``/dc/input`` raw and keeps three times per message (module
    docstring). With ``with_designer``, the designer (paper example, DC,
    strict) runs too, idle over the first half of the steady part; from then on this
    process calls its redesign service back to back until the plant has finished.
    ``designer_executor`` is the designer's ``executor`` parameter (default
    ``node_executor``). ``plan`` (:func:`cpu_plan`) pins plant and controller to
    ``plan['loop']`` and the designer and this process to ``plan['rest']`` for the run.

    Returns
    -------
    dict
        ``steady``: :func:`loop_statistics` by publication time, from ``warmup`` steps after
        the first step seen with its input (``warmup`` is a tenth of the steps, at least 200);
        ``steady_reception`` and ``steady_callback``: the same by arrival in this process
        (module docstring); with the designer, ``designer_idle`` (before the first redesign)
        and ``during_redesign`` (from the start of the first to the end of the last
        redesign), each with both twins, and ``redesigns`` (count, statuses,
        :func:`summary` of the round trips); ``states_seen``, ``inputs_seen`` (``steps + 1``,
        or more with the designer), ``bench_lag_ms``.

    Raises
    ------
    BenchError
        A node did not start, or the loop stalled before ``steps``.

    """
    install_root = find_install_root() if install_root is None else install_root
    base = dict(os.environ)
    base.pop('ROS_DOMAIN_ID', None)  # a fresh domain for every loop
    env = isolated_ros_env(base)
    confine_to_localhost()
    own_cpus = set(allowed_cpus())
    if plan:
        pin_process(set(plan['rest']))  # before rclpy starts this process's DDS threads
    params = _loop_parameters(steps, with_designer, log_dir, node_executor, designer_executor,
                              plan)
    run = _LoopRun(steps, Context(), int(env['ROS_DOMAIN_ID']))
    reports = []
    try:
        run.start(params, env, log_dir, install_root)
        progress('  loop running (%d steps%s)' % (
            steps, ', redesigning back to back' if with_designer else ''))
        run.run_to_end()
    finally:
        reports = run.close()
        if plan:
            pin_process(own_cpus)
    return _loop_results(run, steps, node_executor, reports)


def _loop_results(run, steps, node_executor, reports):
    """Return the JSON entries of a finished :class:`_LoopRun` (see :func:`run_loop`)."""
    first_key = steady_start_key(run.states['source'], run.inputs['source'], run.warmup)
    out = {'steps': int(steps), 'states_seen': len(run.states['source']),
           'inputs_seen': len(run.inputs['source']), 'warmup_steps': run.warmup,
           'steady_from_step': first_key // PLANT_DT_NS, 'node_executor': node_executor,
           'bench_lag_ms': summary([lag / 1e6 for key, lag in run.state_lag.items()
                                    if key >= first_key]),
           'stops': [str(report) for report in reports]}
    run.statistics('steady', first_key, out)
    redesigner = run.redesigner
    if redesigner is not None:
        statuses = {}
        for _, status in redesigner.calls:
            statuses[status] = statuses.get(status, 0) + 1
        out['redesigns'] = {'count': len(redesigner.calls), 'statuses': statuses,
                            'round_trip_ms': summary([duration for duration, _
                                                      in redesigner.calls])}
        if redesigner.first_start_ns is None:
            raise BenchError('no redesign completed during the loop')
        run.statistics('during_redesign', first_key, out,
                       (redesigner.first_start_ns, redesigner.last_end_ns))
        run.statistics('designer_idle', first_key, out, (0, redesigner.first_start_ns - 1))
    return out


# -- report -----------------------------------------------------------------------------------

def evaluate_targets(results):
    """
    Return ``{name: {target, measured, met}}`` for the speed targets (:data:`TARGETS`).

    The p99 during redesign is compared with ``1.2 x loop_p99_ms``; a figure that was not
    measured gives ``measured = None`` and ``met = False``.
    """
    targets = {}
    for name, (key, comparison, bound, text) in TARGETS.items():
        measured = results.get(key)
        limit = bound
        if name == 'loop_p99_during_redesign':
            base = results.get('loop_p99_ms')
            limit = None if base is None else bound * base
            text = '%s (= %s ms)' % (text, 'n/a' if limit is None else '%.3g' % limit)
        if measured is None or limit is None:
            met = False
        else:
            met = measured <= limit if comparison == '<=' else measured >= limit
        targets[name] = {'target': text, 'measured': measured, 'met': bool(met)}
    return targets


def _ms(value, digits=2):
    return 'n/a' if value is None else '%.*f' % (digits, value)


def _backend_cell(entry):
    if 'skipped' in entry:
        return 'skipped'
    return '%s (n=%d)' % (_ms(entry['median'], 1), entry['n'])


# (results key, label, digits) of the measurement rows of the report.
TABLE_ROWS = (
    ('redesign_ms_median', 'redesign median, clarabel direct (ms)', 2),
    ('redesign_ms_p90', 'redesign p90, clarabel direct (ms)', 2),
    ('cvxpy_ms_median', 'redesign median, fresh cvxpy problem (ms)', 1),
    ('cvxpy_ms_p90', 'redesign p90, fresh cvxpy problem (ms)', 1),
    ('speedup_vs_cvxpy', 'speedup_vs_cvxpy (x)', 2),
    ('learned_redesign_ms_median', 'learned redesign median, 2000 pairs (ms)', 1),
    ('jacobians_redesign_2000_ms_median', 'jacobians redesign median, same 2000 pairs (ms)',
     1),
    ('learned_over_jacobians', '  learned / jacobians (x)', 2),
    ('bag_design_ms_median', 'design BAG median, read + pair + design (ms)', 0),
    ('bag_design_soft_ms_median', '  the same with relax soft (ms)', 0),
    ('bag_read_floor_ms_median', '  rosbags read + deserialise alone (ms)', 0),
    ('bag_over_floor', '  design BAG / read alone (x)', 2),
    ('rollout_cartpole_ms_median', 'MuJoCo cart-pole rollouts, every CPU (ms)', 0),
    ('rollout_cartpole_ms_one_thread', '  the same on one thread (ms)', 0),
    ('rollout_paper_example_ms', '  paper example, vectorised (ms)', 1),
    ('rollout_cartpole_over_paper_example', '  cart-pole / paper example (x)', 1),
    ('acceptance_batch_ms', 'acceptance: one batch 300 x 1000 (ms)', 1),
    ('acceptance_test_ms', 'acceptance: whole test, 2000 pairs (ms)', 1),
    ('acceptance_worst_case_ms', 'acceptance: worst case, 6 batches (ms)', 1),
    ('loop_hz', 'lockstep loop rate (Hz)', 0),
    ('loop_p50_ms', 'step latency p50 (ms)', 3),
    ('loop_p99_ms', 'step latency p99 (ms)', 3),
    ('loop_p99_ms_reception', '  p99 by arrival here, DDS reception (ms)', 3),
    ('loop_p99_ms_callback', '  p99 by arrival here, callback (ms)', 3),
    ('loop_hz_single_executor', 'loop rate, SingleThreadedExecutor (Hz)', 0),
    ('loop_p50_ms_single_executor', 'step latency p50, SingleThreadedExecutor (ms)', 3),
    ('loop_p99_ms_single_executor', 'step latency p99, SingleThreadedExecutor (ms)', 3),
    ('loop_hz_designer_idle', 'loop rate, designer idle (Hz)', 0),
    ('loop_p99_ms_designer_idle', 'step latency p99, designer idle (ms)', 3),
    ('loop_hz_during_redesign', 'loop rate during redesign (Hz)', 0),
    ('loop_p50_ms_during_redesign', 'step latency p50 during redesign (ms)', 3),
    ('loop_p99_ms_during_redesign', 'step latency p99 during redesign (ms)', 3),
    ('loop_p99_ms_during_redesign_reception', '  p99 by arrival here, DDS reception (ms)',
     3),
    ('loop_p99_ms_during_redesign_callback', '  p99 by arrival here, callback (ms)', 3),
    ('loop_hz_unpinned', 'loop rate, not pinned (Hz)', 0),
    ('loop_p99_ms_unpinned', 'step latency p99, not pinned (ms)', 3),
    ('loop_p99_ms_designer_idle_unpinned', 'step latency p99, designer idle, not pinned '
     '(ms)', 3),
    ('loop_p99_ms_during_redesign_unpinned', 'step latency p99 during redesign, not '
     'pinned (ms)', 3),
)


def _measurement_lines(results):
    """Return the data set line and one line per measurement present in ``results``."""
    lines = []
    redesign = results.get('redesign')
    if redesign:
        data = redesign['dataset']
        lines.append('data set: paper_example, %d samples, x, u ~ N(0, %.3g^2), seed %d: %d '
                     'hull vertices; dc gamma %g %s, strict margin %.3g'
                     % (data['n_samples'], data['scale'], data['seed'], data['n_vertices'],
                        data['gamma'], data['status'], data['strict_margin']))
    lines.append('%-44s %14s' % ('measurement', 'value'))
    for key, label, digits in TABLE_ROWS:
        if key in results:
            lines.append('%-44s %14s' % (label, _ms(results[key], digits)))
    if redesign:
        for backend in ('clarabel', 'cvxpy'):
            phases = redesign[backend]['phases_ms']
            lines.append('  %-8s phases (median ms): %s' % (backend, ', '.join(
                '%s %.2f' % (name, value) for name, value in phases.items())))
    return lines


def _loop_lines(results):
    """Return the lines that say how each loop run went."""
    lines = []
    if 'loop_executor' in results:
        plan = results.get('cpu_plan')
        lines.append('  loop figures: plant and controller with executor %r, linear plant, '
                     'lockstep, %s' % (results['loop_executor'],
                                       'plant and controller on CPU %s, the rest on %s'
                                       % (plan['loop'], plan['rest']) if plan
                                       else 'not pinned'))
    for label in ('loop', 'loop_single_executor', 'loop_during_redesign', 'loop_unpinned',
                  'loop_during_redesign_unpinned'):
        loop = results.get(label)
        if not loop:
            continue
        text = ('  %s: states/inputs seen %d/%d of %d, steady from step %d, %d steady steps, '
                'bench lag p99 %s ms' % (
                    label, loop['states_seen'], loop['inputs_seen'], loop['steps'] + 1,
                    loop['steady_from_step'], loop['steady']['steps'],
                    _ms(loop['bench_lag_ms']['p99'], 1)))
        if 'redesigns' in loop:
            redesigns = loop['redesigns']
            text += '; %d redesigns in %d steps (%s), round trip median %s ms' % (
                redesigns['count'], loop['during_redesign']['steps'],
                ', '.join('%s %d' % item for item in sorted(redesigns['statuses'].items())),
                _ms(redesigns['round_trip_ms']['median'], 1))
        lines.append(text)
    return lines


def _scaling_lines(results):
    """Return the targets and the scaling table."""
    lines = ['targets:']
    for name, target in results.get('targets', {}).items():
        lines.append('  %-36s measured %-10s %s' % (
            target['target'], _ms(target['measured'], 3), 'met' if target['met'] else 'NOT met'))
    if results.get('scaling'):
        lines.append('scaling (dc gamma %g; median ms, n runs):' % GAMMA)
        lines.append('  %-10s %8s %4s %4s %6s %16s %16s %7s  %s' % (
            'case', 'samples', 'n_x', 'n_u', 'verts', 'clarabel', 'cvxpy', 'ratio', 'status'))
        for row in results['scaling']:
            cvxpy = row['cvxpy']
            lines.append('  %-10s %8d %4d %4d %6d %16s %16s %7s  %s' % (
                row['case'], row['n_samples'], row['n_x'], row['n_u'], row['n_vertices'],
                _backend_cell(row['clarabel']), _backend_cell(cvxpy),
                _ms(row['ratio'], 1), row['clarabel'].get('status', '?')))
            if 'skipped' in cvxpy:
                lines.append('             cvxpy skipped: %s' % cvxpy['skipped'])
    return lines


def format_table(results):
    """Return the human-readable report: measurements, loop runs, targets, scaling rows."""
    return '\n'.join(_measurement_lines(results) + _loop_lines(results)
                     + _scaling_lines(results))


def loop_runs(executor, quick, plan=None):
    """
    Return the loop measurements: ``(label, with_designer, node executor, suffix, plan)``.

    ``loop`` and ``loop_during_redesign`` use ``executor`` and the CPU ``plan`` (the
    headline figures); unless ``quick`` or ``executor`` is already the default,
    ``loop_single_executor`` repeats the first with the nodes' default
    SingleThreadedExecutor, the baseline; with a ``plan`` and not ``quick``,
    ``loop_unpinned`` and ``loop_during_redesign_unpinned`` repeat the headline pair
    without pinning, for comparison.
    """
    runs = [('loop', False, executor, '', plan)]
    if not quick and executor != EXECUTORS[0]:
        runs.append(('loop_single_executor', False, EXECUTORS[0], '_single_executor', plan))
    runs.append(('loop_during_redesign', True, executor, '', plan))
    if plan and not quick:
        runs.append(('loop_unpinned', False, executor, '_unpinned', None))
        runs.append(('loop_during_redesign_unpinned', True, executor, '_unpinned', None))
    return runs


def _loop_with_retry(steps, with_designer, log_dir, executor, plan=None):
    """
    Run :func:`run_loop`; once more if discovery hid half of the steady part from us.

    The plant starts when it has matched its own peers; the controller may match this
    process's reader a discovery round later, and the inputs until then are not seen here.
    """
    for attempt in (1, 2):
        try:
            run = run_loop(steps, with_designer,
                           os.path.join(log_dir, 'attempt%d' % attempt), node_executor=executor,
                           plan=plan)
        except DiscoveryError as error:
            if attempt == 2:
                raise
            progress('  %s; again' % error)
            continue
        wanted = (steps - run['warmup_steps']) // 2
        if run['steady']['latency']['n'] >= wanted or attempt == 2:
            run['attempts'] = attempt
            return run
        progress('  only %d of %d steady steps seen with their input (discovery); again'
                 % (run['steady']['latency']['n'], steps - run['warmup_steps']))


def measure_loops(steps, executor, quick, log_dir, plan=None):
    """Run the loop measurements of :func:`loop_runs`; return the JSON entries they give."""
    results = {}
    for label, with_designer, node_executor, suffix, run_plan in loop_runs(executor, quick,
                                                                           plan):
        pinning = ('loop on CPU %s, the rest on %s' % (run_plan['loop'], run_plan['rest'])
                   if run_plan else 'not pinned')
        progress('%s: plant and controller%s as processes (executor %s, %s), %d lockstep '
                 'steps' % (label, ' and designer' if with_designer else '', node_executor,
                            pinning, steps))
        run = _loop_with_retry(steps, with_designer, os.path.join(log_dir, label),
                               node_executor, run_plan)
        run['cpu_plan'] = run_plan
        results[label] = run
        parts = ((('during_redesign', '_during_redesign' + suffix),
                  ('designer_idle', '_designer_idle' + suffix))
                 if with_designer else (('steady', suffix),))
        for part, key_suffix in parts:
            # Headline from the publication times (see the module docstring); the same
            # figures by reception and by callback time for comparison.
            for clock_suffix in ('', '_reception', '_callback'):
                stats = run[part + clock_suffix]
                results['loop_hz' + key_suffix + clock_suffix] = stats['hz']
                results['loop_p50_ms' + key_suffix + clock_suffix] = stats['latency']['median']
                results['loop_p99_ms' + key_suffix + clock_suffix] = stats['latency']['p99']
            progress('  %s: %.0f Hz, latency p50 %s ms, p99 %s ms' % (
                part, results['loop_hz' + key_suffix] or 0.0,
                _ms(results['loop_p50_ms' + key_suffix], 3),
                _ms(results['loop_p99_ms' + key_suffix], 3)))
    return results


def rollout_results(quick):
    """Return the JSON entries of :func:`measure_rollouts` (quick: a small batch, once)."""
    rollouts = (measure_rollouts(1, QUICK_ROLLOUT_TRIALS, QUICK_ROLLOUT_STEPS) if quick
                else measure_rollouts(ROLLOUT_REPEATS))
    return {'rollouts': rollouts, 'rollout_cartpole_ms_median': rollouts['cartpole_ms'],
            'rollout_cartpole_ms_one_thread': rollouts['cartpole_ms_one_thread'],
            'rollout_paper_example_ms': rollouts['cases']['paper_example']['median'],
            'rollout_cartpole_over_paper_example': rollouts['cartpole_over_paper_example']}


def run_bench(quick=False, loop=True, steps=None, log_dir=None, executor='events', pin=True):
    """
    Run every measurement; return the JSON object (see the module docstring).

    Parameters
    ----------
    quick : bool
        Fewer repetitions, fewer scaling rows and a shorter loop (for tests).
    loop : bool
        Run the multi-process loop measurements.
    steps : int, optional
        Loop steps (default :data:`LOOP_STEPS`, quick :data:`QUICK_LOOP_STEPS`).
    log_dir : str, optional
        Directory for the nodes' logs and parameter files (default: a temporary one).
    executor : {'events', 'single'}
        The ``executor`` parameter of plant and controller for the headline loop figures.
    pin : bool
        Pin the loop to one CPU and the rest to the others (:func:`cpu_plan`) for the
        headline loop figures.

    """
    started = time.perf_counter()
    results = {'quick': bool(quick), 'cpus': os.cpu_count(),
               'load_average_start': list(os.getloadavg())}
    redesign = measure_redesign(QUICK_REPEATS if quick else REPEATS,
                                CVXPY_QUICK_REPEATS if quick else REPEATS)
    results['redesign'] = redesign
    results['redesign_ms_median'] = redesign['clarabel']['median']
    results['redesign_ms_p90'] = redesign['clarabel']['p90']
    results['cvxpy_ms_median'] = redesign['cvxpy']['median']
    results['cvxpy_ms_p90'] = redesign['cvxpy']['p90']
    results['speedup_vs_cvxpy'] = redesign['speedup_vs_cvxpy']
    learned = measure_learned_redesign(QUICK_REPEATS if quick else LEARNED_REPEATS)
    results['learned_redesign'] = learned
    results['learned_redesign_ms_median'] = learned['learned']['median']
    results['jacobians_redesign_2000_ms_median'] = learned['jacobians']['median']
    results['learned_over_jacobians'] = learned['ratio']
    bags = measure_bag_design(1 if quick else BAG_REPEATS,
                              QUICK_BAG_PAIRS if quick else BAG_PAIRS)
    results['bag_design'] = bags
    results['bag_design_ms_median'] = bags['total']['median']
    results['bag_design_soft_ms_median'] = bags['total_soft']['median']
    results['bag_read_floor_ms_median'] = bags['floor']['median']
    results['bag_over_floor'] = bags['total_over_floor']
    results.update(rollout_results(quick))
    acceptance = measure_acceptance(QUICK_REPEATS if quick else ACCEPTANCE_REPEATS)
    results['acceptance'] = acceptance
    for key in ('batch_ms', 'test_ms', 'worst_case_ms'):
        results['acceptance_' + key] = acceptance[key]
    if loop:
        steps = (QUICK_LOOP_STEPS if quick else LOOP_STEPS) if steps is None else steps
        results['loop_executor'] = executor
        plan = cpu_plan(pin)
        results['cpu_plan'] = plan
        with tempfile.TemporaryDirectory(prefix='dc_bench_') as scratch:
            results.update(measure_loops(steps, executor, quick, log_dir or scratch, plan))
    results['scaling'] = scaling_rows(
        samples=QUICK_SCALING_SAMPLES if quick else SCALING_SAMPLES,
        state_dims=QUICK_SCALING_STATE_DIMS if quick else SCALING_STATE_DIMS,
        repeats=QUICK_SCALING_REPEATS if quick else SCALING_REPEATS)
    results['targets'] = evaluate_targets(results)
    results['load_average_end'] = list(os.getloadavg())
    results['wall_time_s'] = time.perf_counter() - started
    return results


def build_parser():
    """Return the argument parser of ``bench``."""
    parser = argparse.ArgumentParser(
        prog='bench', description='Measure the redesign time, its speed-up over cvxpy, the '
        'lockstep loop rate and step latency (also during redesigns), and scaling rows.')
    parser.add_argument('--json', metavar='FILE', help='also write the results to FILE')
    parser.add_argument('--quick', action='store_true',
                        help='fewer repetitions, fewer scaling rows, a short loop (tests)')
    parser.add_argument('--no-loop', action='store_true',
                        help='skip the multi-process loop measurements')
    parser.add_argument('--steps', type=int, help='lockstep steps per loop measurement '
                        '(default %d, quick %d)' % (LOOP_STEPS, QUICK_LOOP_STEPS))
    parser.add_argument('--executor', choices=EXECUTORS, default='events',
                        help='plant and controller executor for the headline loop figures '
                        '(default events; then a baseline run with single follows)')
    parser.add_argument('--log-dir', help='keep the logs of the nodes here (default: a '
                        'temporary directory)')
    parser.add_argument('--bags-only', action='store_true',
                        help='only the design BAG measurement (100,000 pairs, 7 runs)')
    parser.add_argument('--rollouts-only', action='store_true',
                        help='only the MuJoCo cart-pole rollouts beside the paper example')
    parser.add_argument('--no-pin', action='store_true',
                        help='do not pin the loop to its own CPU (by default plant and '
                        'controller get the last CPU, the designer and the bench the others)')
    return parser


def main(argv=None):
    """Run the benchmark; print the table; exit 0 (1 if a measurement failed)."""
    args = build_parser().parse_args(argv)
    if args.steps is not None and args.steps < 400:
        build_parser().error('--steps: expected at least 400')
    if args.bags_only:
        bags = measure_bag_design(1 if args.quick else BAG_REPEATS,
                                  QUICK_BAG_PAIRS if args.quick else BAG_PAIRS)
        results = {'quick': bool(args.quick), 'cpus': os.cpu_count(), 'bag_design': bags,
                   'bag_design_ms_median': bags['total']['median'],
                   'bag_design_soft_ms_median': bags['total_soft']['median'],
                   'bag_read_floor_ms_median': bags['floor']['median'],
                   'bag_over_floor': bags['total_over_floor']}
        results['targets'] = {name: value for name, value in
                              evaluate_targets(results).items() if name.startswith('bag')}
        print('\n'.join(_measurement_lines(results)))
        if args.json:
            save_json(args.json, results)
        return 0
    if args.rollouts_only:
        results = {'quick': bool(args.quick), 'cpus': os.cpu_count(),
                   **rollout_results(args.quick)}
        results['targets'] = {name: value for name, value in
                              evaluate_targets(results).items() if name.startswith('rollout')}
        print('\n'.join(_measurement_lines(results) + _scaling_lines(results)))
        if args.json:
            save_json(args.json, results)
        return 0
    try:
        results = run_bench(quick=args.quick, loop=not args.no_loop, steps=args.steps,
                            log_dir=args.log_dir, executor=args.executor, pin=not args.no_pin)
    except BenchError as error:
        progress('failed: %s' % error)
        return 1
    print(format_table(results))
    if args.json:
        save_json(args.json, results)
        progress('wrote %s' % args.json)
    return 0


if __name__ == '__main__':
    sys.exit(main())
