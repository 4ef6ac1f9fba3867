"""
System test of the live loop (docs/interfaces.md): three node processes over real DDS.

Four loops, each in a ROS domain of its own, each with plant, controller and designer as
separate processes started from the colcon install, and an observer node in the test
process that records ``/dc/state``, ``/dc/input`` and ``/diagnostics`` and calls
``/dc_designer/redesign``:

* ``TestCertifiedRedesign``: a linear plant for which a strictly certified gain exists, in
  lockstep with ``max_steps`` (set at run time once the new gain is in force) so that the
  number of steps is fixed. A redesign publishes a
  certified gain, the controller's inputs then follow it (``u - K x ~ N(0, V)``), and the
  designer recorded exactly one pair per plant step.
* ``TestRefusedRedesign``: the paper example, whose strict DC design on data of the
  conservative gain ``K0`` is infeasible: the redesign is refused and ``K0`` stays in force.
* ``TestFixedPointRedesign``: the same loop with ``relax: fixedpoint``: the designer
  iterates design and data region on the model in its solver process and publishes a gain
  that is not certified but validated on fresh model rollouts, with that bound in the answer.
* ``TestShippedConfiguration``: the parameters the launch file loads, as installed: the
  first redesign after the demo's first block publishes a gain, and the controller takes it.

Statistics: with ``n`` pairs ``(x_k, u_k)`` and ``r_k = u_k - K x_k = v_k ~ N(0, V)``
independent of ``x_k``, the residual mean has standard error ``sqrt(V / n)``, the sample
variance ``V sqrt(2 / n)``, and the least-squares gain ``K_hat`` of ``u`` on ``x`` satisfies
``(K_hat - K) X'X (K_hat - K)' / V ~ chi2(n_x)``. Tolerances are ``Z = 4.5`` standard errors
and the chi-square quantile at ``1e-4`` (false alarm rate about 1e-5 per check).
"""

import math
import os
import re
import time

from dc_common.contract import PLANT_NODE
from dc_designer.harness.live_demo import RUN_LOCAL, shipped_parameters
from dc_designer.harness.processes import descendants, find_install_root, read_environ
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
from probes import (controller_gain, designer_samples, K_START, LINEAR, LINEAR_W, PAPER_K0,
                    PROGRESS_TIMEOUT_S, redesign_and_await_gain)
import pytest
from rcl_interfaces.srv import SetParameters
from rclpy.parameter import Parameter

Z = 4.5
CHI2_2DOF_1E4 = -2.0 * math.log(1e-4)  # chi2(2) quantile at 1 - 1e-4 (18.4)

V = 0.05
# A small DC weight, so that the new gain differs clearly from K_START (with gamma 10 the
# design stays within ~0.01 of the gain that produced the data: nothing to tell apart).
LINEAR_GAMMA = 0.1
# The plant starts with no step limit, and max_steps is set at run time once the new gain is
# in force and the observer holds MIN_PAIRS_AFTER_SWITCH pairs under it, STOP_AHEAD_STEPS
# past the plant's last report (slack for the steps the loop takes until the set arrives: at
# full speed, 1-2.5 kHz, about a second's worth). A set for a step already passed is
# refused, and made again further ahead of the step the refusal names.
STOP_AHEAD_STEPS = 3000
STOP_ATTEMPTS = 5
# A starved test process once waited more than 5 s for a report of a full-speed loop.
DIAGNOSTICS_WAIT_S = 30.0
OBSERVED_PAIRS_TIMEOUT_S = 120.0
# Far above any answer time: every step waits for the input answering its state.
LOCKSTEP_TIMEOUT_S = 10.0
QUIESCENCE_TIMEOUT_S = 10.0
REDESIGN_AFTER_STEPS = 500
# Steps skipped after the first input count the controller reported with the new gain in
# force: slack for an input computed under the old gain while the gain was being swapped.
SWITCH_MARGIN_STEPS = 100
MIN_PAIRS_AFTER_SWITCH = 1500

PAPER_STEPS = 500
PAPER_PAIRS_AFTER = 1000
# The fixedpoint loop also runs pinned: plant and controller on the last CPU, the designer
# (and its solver process) on the first.
LOOP_CPUS = [os.cpu_count() - 1]
DESIGNER_CPUS = [0]


def gain_fit(X, U, K, covariance):
    """
    Return how well ``u = K x + v``, ``v ~ N(0, V)`` explains the pairs (single input).

    Returns
    -------
    dict
        ``n``, residual ``mean`` and ``var``, their tolerances ``mean_tol`` (absolute) and
        ``var_tol`` (relative), the least-squares gain ``K_hat`` and ``chi2`` of ``K``.

    """
    X, U = np.asarray(X, dtype=float), np.asarray(U, dtype=float)
    K = np.asarray(K, dtype=float).reshape(1, -1)
    n = X.shape[0]
    residual = U[:, 0] - X @ K[0]
    K_hat = np.linalg.lstsq(X, U[:, 0], rcond=None)[0]
    delta = K_hat - K[0]
    return {'n': n, 'mean': float(np.mean(residual)), 'var': float(np.var(residual, ddof=1)),
            'mean_tol': Z * math.sqrt(covariance / n), 'var_tol': Z * math.sqrt(2.0 / n),
            'K_hat': K_hat.tolist(), 'chi2': float(delta @ (X.T @ X) @ delta / covariance)}


def wait_for_observed_pairs(loop, first, count):
    """Wait (bounded) until the observer holds ``count`` pairs from step ``first`` on."""
    deadline = time.monotonic() + OBSERVED_PAIRS_TIMEOUT_S
    while len(loop.observer.pairs(first)[0]) < count:
        loop.check_alive()
        if time.monotonic() > deadline:
            pytest.fail('the observer holds %d of %d pairs after step %d after %g s'
                        % (len(loop.observer.pairs(first)[0]), count, first,
                           OBSERVED_PAIRS_TIMEOUT_S))
        time.sleep(0.25)  # pairs() holds the observer's lock: poll gently


def stop_plant_at(loop, at_least):
    """
    Set the plant's ``max_steps`` at run time to a step not yet passed, ``>= at_least``.

    The first offer is ahead of the step the plant last reported; a refusal names the
    plant's step at that moment, and the next offer is further ahead of it (the lead
    doubling each time, for a loop that outruns a starved test process).
    Returns the ``max_steps`` the plant took.
    """
    step = int(loop.diagnostics('dc_plant', DIAGNOSTICS_WAIT_S)['step'])
    lead = STOP_AHEAD_STEPS
    for _ in range(STOP_ATTEMPTS):
        target = max(at_least, step + lead)
        request = SetParameters.Request(
            parameters=[Parameter('max_steps', value=target).to_parameter_msg()])
        result = loop.observer.call(SetParameters, '/%s/set_parameters' % PLANT_NODE,
                                    request, DIAGNOSTICS_WAIT_S).results[0]
        if result.successful:
            return target
        passed = re.search(r'not yet passed \(>= (\d+)\)', result.reason)
        assert passed, result.reason
        step, lead = int(passed.group(1)), 2 * lead
    pytest.fail('the plant passed every max_steps offered (%d attempts)' % STOP_ATTEMPTS)


def assert_confined(loop):
    """Assert every process of ``loop`` (and its children) runs LOCALHOST in its domain."""
    checked = []
    for process in loop.processes:
        assert process.poll() is None, '%s is not running' % process.role
        for pid in [process.pid] + descendants(process.pid):
            try:
                env = read_environ(pid)
            except OSError:
                continue  # exited meanwhile
            checked.append((process.role, pid))
            assert env.get('ROS_AUTOMATIC_DISCOVERY_RANGE') == 'LOCALHOST', (process.role, pid)
            assert env.get('ROS_DOMAIN_ID') == str(loop.domain_id), (process.role, pid)
    assert {role for role, _ in checked} == {'plant', 'controller', 'designer'}
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


# -- a certified redesign on a linear plant ----------------------------------------------------

@pytest.fixture(scope='class', params=['single', 'events'])
def certified_run(start_loop, request):
    """
    Run the linear loop through one redesign to ``max_steps``; return what was seen.

    Twice: every node spun by the SingleThreadedExecutor, then by the EventsExecutor
    (parameter ``executor``), so the faster executor is held to the same counts.
    """
    matrices = dict(LINEAR, executor=request.param)
    loop = start_loop(
        'linear_%s' % request.param,
        plant=dict(matrices, model='linear', W=LINEAR_W, mode='lockstep', seed=3,
                   on_divergence='halt', input_timeout_s=LOCKSTEP_TIMEOUT_S),
        controller={'K': K_START, 'V': [V], 'seed': 4, 'executor': request.param},
        designer=dict(matrices, model='linear', W=LINEAR_W, V=[V],
                      formulation='dc', gamma=LINEAR_GAMMA, min_samples=50,
                      persist_every=0))
    observer = loop.observer
    run = {'loop': loop}
    loop.wait_for(lambda: observer.latest_step() >= 1, 60.0, 'the first plant steps')
    run['plant_early'] = loop.diagnostics('dc_plant')
    loop.wait_for(lambda: designer_samples(observer) >= REDESIGN_AFTER_STEPS, 60.0,
                  '%d pairs recorded by the designer' % REDESIGN_AFTER_STEPS)
    # Progress, not a rate: a reliable sample lost on a loaded machine is resent after the
    # writer's next heartbeat, and a lockstep loop then pauses for a second or more.
    early_step = int(run['plant_early']['step'])
    loop.wait_for(lambda: int((observer.diagnostics('dc_plant') or {}).get('step', 0))
                  > early_step, PROGRESS_TIMEOUT_S, 'the plant to step on')
    run['plant_later'] = loop.diagnostics('dc_plant')
    redesign_and_await_gain(loop, run, timeout_s=60.0)
    if run['success']:
        # The controller's report counts the inputs it had published when the new gain was
        # already in force: in lockstep from step 0, input k answers step k, so every step
        # from that count on ran under the new gain. (The test's own latest step is no
        # bound: a starved observer's state queue lags the loop by up to a second.)
        run['switch_step'] = (int(run['controller_after']['inputs_published'])
                              + SWITCH_MARGIN_STEPS)
        # The test's observer keeps up with a full-speed loop only in part (its reader holds
        # the newest 1000 samples, a starved process loses older ones: 1375 of 3195 once),
        # so the loop runs on until the observer holds the pairs the statistics need.
        wait_for_observed_pairs(loop, run['switch_step'], MIN_PAIRS_AFTER_SWITCH)
    max_steps = run['max_steps'] = stop_plant_at(
        loop, run.get('switch_step', 0) + MIN_PAIRS_AFTER_SWITCH)
    loop.wait_for(lambda: (observer.diagnostics('dc_plant') or {}).get('finished') == 'true',
                  120.0, 'the plant to reach max_steps=%d' % max_steps)
    # Quiescent: the plant has stopped. A reliable sample lost in transport is resent after
    # the writer's next heartbeat (Fast DDS: every 3 s), so wait until every state and
    # input published has reached the designer (paired or pending, or a bucket of loss).
    deadline = time.monotonic() + QUIESCENCE_TIMEOUT_S
    while True:
        final = run['designer_final'] = loop.diagnostics('dc_designer')
        received = [int(final['samples']) + int(final['unpaired'])
                    + int(final[key]) for key in ('pending_states', 'pending_inputs')]
        if min(received) >= max_steps + 1 or time.monotonic() > deadline:
            break
    run['plant_final'] = loop.diagnostics('dc_plant')
    run['controller_final'] = loop.diagnostics('dc_controller')
    return run


class TestCertifiedRedesign:
    """A linear plant where the strict DC design exists: redesign, apply, count."""

    def test_loop_steps(self, certified_run):
        early = int(certified_run['plant_early']['step'])
        later = int(certified_run['plant_later']['step'])
        assert later > early >= 0
        assert later >= REDESIGN_AFTER_STEPS
        assert certified_run['plant_final']['diverged'] == 'false'

    def test_redesign_publishes_certified_gain(self, certified_run):
        body = certified_run['body']
        assert certified_run['success'] is True, body
        assert body['status'] == 'optimal', body
        assert body['certified'] is True and body['published'] is True, body
        assert body['publish_basis'] == 'certificate', body
        assert body['scope']['points'] == body['n_samples'], 'certified at every point'
        assert body['n_samples'] >= REDESIGN_AFTER_STEPS
        K = np.array(body['K'], dtype=float)
        assert K.shape == (1, 2) and np.all(np.isfinite(K))
        # Independent check of the certificate's claim on the true plant.
        A = np.reshape(LINEAR['linear.A'], (2, 2))
        B = np.reshape(LINEAR['linear.B'], (2, 1))
        assert max(abs(np.linalg.eigvals(A + B @ K))) < 1.0

    def test_controller_applies_the_new_gain(self, certified_run):
        before_version, before_gain = controller_gain(certified_run['controller_before'])
        version, gain = controller_gain(certified_run['controller_after'])
        assert version == before_version + 1
        np.testing.assert_allclose(before_gain, np.reshape(K_START, (1, 2)))
        np.testing.assert_allclose(gain, np.array(certified_run['body']['K']), rtol=1e-12)

    def test_inputs_follow_the_new_gain(self, certified_run):
        observer = certified_run['loop'].observer
        steps, X, U = observer.pairs(certified_run['switch_step'])
        assert len(steps) >= MIN_PAIRS_AFTER_SWITCH, 'only %d pairs after the gain switch' \
            % len(steps)
        K_new = np.array(certified_run['body']['K'])
        fit = gain_fit(X, U, K_new, V)
        assert abs(fit['mean']) < fit['mean_tol'], fit
        assert abs(fit['var'] / V - 1.0) < fit['var_tol'], fit
        assert fit['chi2'] < CHI2_2DOF_1E4, fit
        # Power: the data must tell the new gain from the old one, or the checks above
        # would pass under the old gain too.
        old = gain_fit(X, U, K_START, V)
        assert old['chi2'] > CHI2_2DOF_1E4, ('the test cannot tell the gains apart', fit, old)

    def test_one_recorded_pair_per_plant_step(self, certified_run):
        # The plant took max_steps steps, each with the input answering its state, and
        # published max_steps + 1 states; the controller answered the last one too. The
        # designer records a pair once the next state confirms the input was applied, so
        # one pair per step, and the last state and its answer stay pending.
        plant, designer = certified_run['plant_final'], certified_run['designer_final']
        controller = certified_run['controller_final']
        max_steps = certified_run['max_steps']
        assert plant['finished'] == 'true' and int(plant['step']) == max_steps, plant
        # Every step applied the input answering its state (none held, none refused).
        assert plant['late_inputs'] == '0' and plant['refused_inputs'] == '0', plant
        assert plant['stale_inputs'] == '0', plant
        assert int(controller['inputs_published']) == max_steps + 1, controller
        # dropped_late > 0 with late_inputs == 0: the designer received some u_k after
        # x_{k+1} and took it for late; unpaired > 0: it lost messages (or took them so).
        counts = {key: int(designer[key]) for key in ('samples', 'dropped_late', 'unpaired',
                                                      'pending_states', 'pending_inputs')}
        assert counts == {'samples': max_steps, 'dropped_late': 0, 'unpaired': 0,
                          'pending_states': 1, 'pending_inputs': 1}, (counts, plant)

    def test_processes_confined_to_localhost(self, certified_run):
        assert_confined(certified_run['loop'])


# -- a refused redesign on the paper example ---------------------------------------------------

@pytest.fixture(scope='class')
def refused_run(start_loop):
    """Run the paper example under ``K0``, redesign with ``relax none``; return what was seen."""
    loop = start_loop(
        'paper',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 5,
               'on_divergence': 'reset'},
        controller={'K': PAPER_K0, 'seed': 6},
        designer={'model': 'paper_example', 'formulation': 'dc', 'gamma': 10.0,
                  'relax': 'none', 'min_samples': 50, 'persist_every': 0})
    observer = loop.observer
    run = {'loop': loop}
    loop.wait_for(lambda: designer_samples(observer) >= PAPER_STEPS, 60.0,
                  '%d pairs recorded by the designer' % PAPER_STEPS)
    run['controller_before'] = loop.diagnostics('dc_controller')
    run['success'], run['body'] = observer.redesign(timeout_s=60.0)
    run['call_step'] = observer.latest_step()
    # Pairs the observer holds, not steps the plant took: a starved observer loses some.
    wait_for_observed_pairs(loop, run['call_step'], PAPER_PAIRS_AFTER)
    # Two reports after the answer: a gain published before it would be in by then.
    loop.diagnostics('dc_controller')
    run['controller_after'] = loop.diagnostics('dc_controller')
    return run


class TestRefusedRedesign:
    """The paper example with strict designs only: the redesign is refused, K0 stays."""

    def test_redesign_refused(self, refused_run):
        body = refused_run['body']
        assert refused_run['success'] is False, body
        assert body['status'] == 'infeasible', body
        assert body['certified'] is False and body['published'] is False, body
        assert body['reason'], body
        assert body['n_samples'] >= PAPER_STEPS

    def test_gain_in_force_unchanged(self, refused_run):
        before = controller_gain(refused_run['controller_before'])
        after = controller_gain(refused_run['controller_after'])
        assert after[0] == before[0]
        np.testing.assert_array_equal(after[1], before[1])
        np.testing.assert_allclose(after[1], np.reshape(PAPER_K0, (1, 2)))

    def test_inputs_still_follow_K0(self, refused_run):
        steps, X, U = refused_run['loop'].observer.pairs(refused_run['call_step'])
        assert len(steps) >= PAPER_PAIRS_AFTER
        fit = gain_fit(X, U, PAPER_K0, V)
        assert abs(fit['mean']) < fit['mean_tol'], fit
        assert abs(fit['var'] / V - 1.0) < fit['var_tol'], fit
        assert fit['chi2'] < CHI2_2DOF_1E4, fit

    def test_processes_confined_to_localhost(self, refused_run):
        assert_confined(refused_run['loop'])


# -- the fixedpoint relaxation on the paper example --------------------------------------------

@pytest.fixture(scope='class')
def fixedpoint_run(start_loop):
    """
    Run the paper example under ``K0`` for ``PAPER_STEPS``, redesign with ``relax fixedpoint``.

    The plant stops after ``PAPER_STEPS`` and its first step waits for the designer's readers,
    so the designer records steps ``0 .. PAPER_STEPS - 1`` of seeded noise: the same data, so
    the same gain and the same validation, on every run.
    """
    loop = start_loop(
        'paper_fixedpoint',
        plant={'model': 'paper_example', 'mode': 'lockstep', 'seed': 7,
               'on_divergence': 'reset', 'max_steps': PAPER_STEPS,
               'cpu_affinity': LOOP_CPUS},
        controller={'K': PAPER_K0, 'seed': 8, 'cpu_affinity': LOOP_CPUS},
        designer={'model': 'paper_example', 'formulation': 'dc', 'gamma': 10.0,
                  'relax': 'fixedpoint', 'min_samples': 50, 'persist_every': 0,
                  'cpu_affinity': DESIGNER_CPUS})
    observer = loop.observer
    run = {'loop': loop}
    loop.wait_for(lambda: designer_samples(observer) >= PAPER_STEPS, 60.0,
                  '%d pairs recorded by the designer' % PAPER_STEPS)
    redesign_and_await_gain(loop, run, timeout_s=120.0)
    return run


def thread_affinities(pid):
    """Return ``{tid: set of CPUs}`` for every thread of process ``pid``."""
    out = {}
    for name in os.listdir('/proc/%d/task' % pid):
        try:
            out[int(name)] = os.sched_getaffinity(int(name))
        except ProcessLookupError:
            continue
    return out


class TestFixedPointRedesign:
    """The paper example with ``relax: fixedpoint``: a scoped gain is published."""

    def test_every_thread_and_child_runs_on_its_cpus(self, fixedpoint_run):
        expected = {'plant': set(LOOP_CPUS), 'controller': set(LOOP_CPUS),
                    'designer': set(DESIGNER_CPUS)}
        children = 0
        for process in fixedpoint_run['loop'].processes:
            for pid in [process.pid] + descendants(process.pid):
                affinities = thread_affinities(pid)
                if pid == process.pid:  # the node: its DDS threads are in the check
                    assert len(affinities) > 1, (process.role, pid)
                assert set(map(frozenset, affinities.values())) == {
                    frozenset(expected[process.role])}, (process.role, pid, affinities)
                children += pid != process.pid
        assert children >= 1, 'the designer solver process was checked too'

    def test_redesign_publishes_a_validated_gain(self, fixedpoint_run):
        body = fixedpoint_run['body']
        assert fixedpoint_run['success'] is True, body
        assert body['status'] == 'optimal' and body['relaxation'] == 'fixedpoint', body
        assert body['n_samples'] == PAPER_STEPS, 'every step recorded, from step 0'
        # Never certified on this plant; published on its fresh validation's bound.
        assert body['certified'] is False and body['published'] is True, body
        assert body['basis'] == body['publish_basis'] == 'validation', body
        validation = body['validation']
        assert validation['divergence_upper'] <= 0.02 and validation['rollouts'] == 300, body
        assert body['details']['strict_status'] in ('infeasible', 'uncertified'), body
        assert body['details']['fixedpoint']['rounds_accepted'] >= 1, body

    def test_the_gain_stabilises_the_plant_model(self, fixedpoint_run):
        # Independent of the designer: the linearisation at the origin is Schur under K,
        # and 200 closed loops of the paper example from x0 = 0 stay bounded.
        K = np.array(fixedpoint_run['body']['K'], dtype=float)
        model = make_model('paper_example')
        A, B = model.jacobians(np.zeros((1, 2)), np.zeros((1, 1)))
        assert max(abs(np.linalg.eigvals(A[0] + B[0] @ K))) < 1.0
        run = simulate_closed_loop(model, K, 500, np.random.default_rng(11), x0=np.zeros(2),
                                   trials=200, bound=100.0)
        assert np.all(run.stable)

    def test_controller_applies_the_new_gain(self, fixedpoint_run):
        before_version, _ = controller_gain(fixedpoint_run['controller_before'])
        version, gain = controller_gain(fixedpoint_run['controller_after'])
        assert version == before_version + 1
        np.testing.assert_allclose(gain, np.array(fixedpoint_run['body']['K']), rtol=1e-12)

    def test_processes_confined_to_localhost(self, fixedpoint_run):
        assert_confined(fixedpoint_run['loop'])


# -- the shipped launch parameters ------------------------------------------------------------

SHIPPED_FIRST_BLOCK = 500  # the live demo's first block (--steps-per-iteration)


@pytest.fixture(scope='class')
def shipped_run(start_loop):
    """Run the loop with the installed launch parameters; redesign after the first block."""
    params = shipped_parameters(find_install_root())
    for role, values in RUN_LOCAL.items():
        params[role].update(values)
    params['designer'].pop('output_dir')  # the loop's own temporary directory
    loop = start_loop('shipped', **params)
    observer = loop.observer
    run = {'loop': loop, 'params': params}
    loop.wait_for(lambda: designer_samples(observer) >= SHIPPED_FIRST_BLOCK, 60.0,
                  '%d pairs recorded by the designer' % SHIPPED_FIRST_BLOCK)
    redesign_and_await_gain(loop, run, timeout_s=120.0)
    return run


class TestShippedConfiguration:
    """What ``ros2 launch dc_designer live_loop.launch.py`` runs publishes a gain at once."""

    def test_first_redesign_publishes_a_gain(self, shipped_run):
        body = shipped_run['body']
        assert shipped_run['success'] is True, body
        assert body['status'] == 'optimal' and body['published'] is True, body
        assert body['publish_basis'] in ('certificate', 'validation'), body
        assert body['relaxation'] == shipped_run['params']['designer']['relax'], body

    def test_controller_applies_the_published_step(self, shipped_run):
        before_version, _ = controller_gain(shipped_run['controller_before'])
        version, gain = controller_gain(shipped_run['controller_after'])
        assert version == before_version + 1
        np.testing.assert_allclose(gain, shipped_run['body']['K_published'], rtol=1e-12)

    def test_processes_confined_to_localhost(self, shipped_run):
        assert_confined(shipped_run['loop'])
