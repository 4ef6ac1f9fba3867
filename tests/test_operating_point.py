"""
An operating point through real processes: plant, controller and designer share ``x_eq, u_eq``.

A stable linear plant regulated about ``x_eq = (2, -1)``, ``u_eq = 0.5`` (a simulated offset:
the model runs in deviations, the plant publishes ``x_eq + xi``). The controller applies
``u = u_eq + K (x - x_eq) + v``; the designer centres the recorded pairs on the point and
designs with ``offset: two_stage``.

* the published states hover about ``x_eq`` and the inputs about ``u_eq`` (the model's
  deviations have zero mean, so both means are the point's to within the noise);
* the designer's gain comes from the centred data: the same design as on the deviations,
  and stage two's ``u_bar`` of a linear plant is close to zero (a design on uncentred data
  would see a data mean of ``(2, -1, 0.5)`` and no zero-mean gain could match it);
* an affine policy pushed on ``/dc/gain`` is applied with its offset and reported.
"""

import json
import time

import numpy as np
from probes import Probe, wait_until
import pytest

STABLE = {'linear.A': [0.9, 0.2, 0.0, 0.8], 'linear.B': [0.0, 1.0]}
X_EQ = [2.0, -1.0]
U_EQ = [0.5]
K = [-0.4, -0.5]
STEPS = 800


@pytest.fixture(scope='class')
def point_run(start_loop):
    point = {'x_eq': X_EQ, 'u_eq': U_EQ}
    loop = start_loop(
        'operating_point',
        plant=dict(STABLE, model='linear', W=[0.02, 0.0, 0.0, 0.02], seed=71, mode='lockstep',
                   input_timeout_s=10.0, max_steps=STEPS, **point),
        controller=dict({'K': K, 'V': [0.01], 'seed': 72}, **point),
        designer=dict(STABLE, model='linear', persist_every=0, offset='two_stage',
                      formulation='dc', gamma=1.0, relax='soft', **point),
        probe=Probe, designer_last=True)
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('finished')
                  == 'true', 90.0, 'the plant to finish')
    wait_until(lambda: len(loop.probe.node_inputs()) > STEPS, 10.0, 'the last input')
    time.sleep(1.0)  # the designer's readers drain
    done, body = loop.probe.redesign(120.0)
    steps, positions, _ = loop.probe.node_states()
    return {'loop': loop, 'states': np.array(positions, dtype=float),
            'inputs': np.array(list(loop.probe.node_inputs().values()), dtype=float),
            'redesign': (done, body)}


class TestOperatingPoint:
    """Plant, controller and designer about ``x_eq, u_eq``."""

    def test_states_and_inputs_about_the_operating_point(self, point_run):
        states, inputs = point_run['states'], point_run['inputs']
        assert len(states) > STEPS
        # Deviations of stationary std about 0.2 (x) and 0.1 (u) over 800 correlated steps.
        np.testing.assert_allclose(states[100:].mean(axis=0), X_EQ, atol=0.15)
        np.testing.assert_allclose(inputs[100:].mean(axis=0), U_EQ, atol=0.1)
        assert np.min(np.abs(states[100:, 0])) > 0.5  # never near zero: the point is far off

    def test_designer_designs_on_the_centred_data(self, point_run):
        done, body = point_run['redesign']
        assert body['status'] == 'optimal', body.get('reason')
        assert body['has_gain']
        offset = body['offset']
        assert offset['status'] in ('applied', 'refused'), offset
        # A linear plant and zero-mean deviations: no mean to correct.
        assert np.max(np.abs(offset['candidate'])) < 0.05, offset
        assert offset['x_bar'] is not None and np.max(np.abs(offset['x_bar'])) < 0.1, offset

    def test_affine_policy_applied_with_its_offset(self, point_run):
        loop = point_run['loop']
        probe = loop.probe
        u_bar = 0.25
        probe.publish_gain([[0.0, 0.0]], offset=[u_bar])

        def offset_in_force():
            values = loop.diagnostics('dc_controller') or {}
            return json.loads(values.get('offset', '[0.0]')) == [u_bar]
        wait_until(offset_in_force, 15.0, 'the controller to take the affine policy')
        values = loop.diagnostics('dc_controller')
        assert json.loads(values['gain']) == [[0.0, 0.0]]
