"""
Three inputs through the live loop: plant -> controller (with its supervisor) -> designer.

The plant is linear (four states, one unstable mode, ``n_u = 3``), so the designer's robust
design on its one-point hull is the Riccati gain: the published ``K`` (3 x 4) must be
scipy's, the controller must apply it to every state from one step on, it must hold
through its probation, and a gain pushed on ``/dc/gain`` under which the first state grows
by 1.33 per step must be reverted to it with the state below the supervisor's bound.
(``n_u = 2`` through the nodes and the bridge: tests/test_mujoco_robot.py, the two-link
arm.)
"""

from dc_common.contract import CONTROLLER_NODE
import numpy as np
from probes import (controller_gain, counter, designer_samples, gain_msg, Probe,
                    redesign_and_await_gain, wait_until)
import pytest
import scipy.linalg

A = np.array([[1.03, 0.10, 0.00, 0.00],
              [0.00, 0.95, 0.10, 0.00],
              [0.00, 0.00, 0.90, 0.05],
              [0.02, 0.00, 0.00, 0.85]])
B = np.array([[0.0, 0.1, 0.0, 0.0],
              [0.0, 0.0, 0.0, 0.1],
              [0.1, 0.0, 0.05, 0.0]]).T
N_X, N_U = B.shape
LINEAR = {'model': 'linear', 'linear.A': A.ravel().tolist(), 'linear.B': B.ravel().tolist()}
GAIN_DIMS = [('rows', N_U, N_U * N_X), ('cols', N_X, N_X)]
PAIRS_BEFORE_REDESIGN = 300
PROBATION = 200
STATE_BOUND, MARGIN = 50.0, 0.5
# Positive feedback of x1 through the third input: A + B K_BAD has x1 -> 1.33 x1.
K_BAD = np.zeros((N_U, N_X))
K_BAD[2, 0] = 3.0


def riccati(Q, R):
    """Return the LQR gain of (A, B) from scipy's Riccati solver, ``u = K x``."""
    P = scipy.linalg.solve_discrete_are(A, B, Q, R)
    return -np.linalg.solve(R + B.T @ P @ B, B.T @ P @ A)


K0 = riccati(np.eye(N_X), 100.0 * np.eye(N_U))  # slow, stabilising


def explained_by(K, X, U):
    """Return which pairs ``(x, u)`` satisfy ``u = K x`` (to rounding)."""
    return np.all(np.isclose(U, X @ K.T, rtol=1e-9, atol=1e-12), axis=1)


@pytest.fixture(scope='class')
def three_input_run(start_loop):
    loop = start_loop(
        'three_inputs',
        plant=dict(LINEAR, mode='lockstep', seed=81, W=(0.01 * np.eye(N_X)).ravel().tolist()),
        # No exploration noise: every input is exactly K x of its state.
        controller={'n_x': N_X, 'n_u': N_U, 'K': K0.ravel().tolist(), 'V': [0.0] * N_U,
                    'seed': 82, 'supervise': True, 'supervise_state_bound': STATE_BOUND,
                    'supervise_margin': MARGIN, 'supervise_steps': PROBATION},
        designer=dict(LINEAR, formulation='robust', relax='none', accept='none',
                      min_samples=100, persist_every=0),
        probe=Probe)
    run = {'loop': loop}

    def events(kind):
        return [e for e in loop.probe.supervisor_events() if e['kind'] == kind]

    loop.wait_for(lambda: designer_samples(loop.observer) >= PAIRS_BEFORE_REDESIGN, 120.0,
                  '%d pairs recorded' % PAIRS_BEFORE_REDESIGN)
    redesign_and_await_gain(loop, run, timeout_s=120.0, gain_timeout_s=30.0)
    assert run['success'], run['body']  # success: the gain was published
    K_new = np.array(run['body']['K'], dtype=float).reshape(N_U, N_X)
    wait_until(lambda: events('held'), 120.0, 'the new gain to hold')
    run['pairs_before_push'] = loop.observer.pairs()
    loop.probe.inject('/dc/gain', [gain_msg(K_BAD.ravel(), GAIN_DIMS)], readers=2)
    wait_until(lambda: events('revert'), 60.0, 'the supervisor to revert')
    first = counter(loop.diagnostics('dc_plant'), 'step')
    loop.wait_for(lambda: counter(loop.diagnostics('dc_plant'), 'step') > first + 200, 60.0,
                  '200 steps after the revert')
    run.update(K_new=K_new, events=loop.probe.supervisor_events(),
               plant=loop.diagnostics('dc_plant'),
               controller=loop.diagnostics(CONTROLLER_NODE))
    return run


class TestThreeInputs:
    """A 3 x 4 gain designed, published, followed, held and defended by the supervisor."""

    def test_the_published_gain_is_the_riccati_gain(self, three_input_run):
        body = three_input_run['body']
        assert body['status'] == 'optimal' and body['publish_basis'] == 'certificate', body
        expected = riccati(np.eye(N_X), np.eye(N_U))
        np.testing.assert_allclose(three_input_run['K_new'], expected,
                                   atol=1e-4 * np.max(np.abs(expected)))
        _, gains = controller_gain(three_input_run['controller_after'])
        np.testing.assert_allclose(np.array(gains), three_input_run['K_new'], rtol=1e-12)

    def test_every_input_is_the_gain_in_force_times_the_state(self, three_input_run):
        steps, X, U = three_input_run['pairs_before_push']
        old, new = explained_by(K0, X, U), explained_by(three_input_run['K_new'], X, U)
        assert U.shape[1] == N_U and np.all(old | new), steps[~(old | new)]
        first_new = int(np.argmax(new & ~old))
        assert first_new > 0 and np.all(old[:first_new]) and np.all(new[first_new:])

    def test_the_pushed_gain_was_reverted_to_the_designed_one(self, three_input_run):
        kinds = [e['kind'] for e in three_input_run['events']]
        assert kinds == ['held', 'revert'], three_input_run['events']
        revert = three_input_run['events'][-1]
        np.testing.assert_allclose(revert['restored_gain'], three_input_run['K_new'],
                                   rtol=1e-15)
        assert three_input_run['controller']['gain_source'] == 'supervisor'
        plant = three_input_run['plant']
        assert float(plant['max_abs_x']) < STATE_BOUND
        assert plant['diverged'] == 'false' and counter(plant, 'divergences') == 0
