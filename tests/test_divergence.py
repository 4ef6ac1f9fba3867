"""
A diverging plant: an unstable linear plant under a zero gain leaves the divergence bound.

* ``TestDivergenceHalt``: with ``on_divergence=halt`` the divergence is reported once,
  ``diverged`` and ``halted`` are true, the plant steps no more and the diverged state is
  never published.
* ``TestDivergenceReset``: with ``on_divergence=reset`` it is reported once, counted each
  time, and the plant restarts from ``x0`` (skipping one step number) until ``max_steps``.

The designer starts last, once the probe's reader matched the plant's writer, so the probe
sees every state from step 0.
"""

import re
import time

import numpy as np
from probes import counter, Probe
import pytest

UNSTABLE = {'linear.A': [1.2, 0.1, 0.0, 1.1], 'linear.B': [0.0, 0.5]}
X0 = [1.0, 1.0]
BOUND = 100.0
RESET_MAX_STEPS = 600
RESET_RATE_HZ = 100.0
DIVERGED_LOG = r'state diverged at step \d+'


def divergence_loop(start_loop, policy, **plant):
    """Start the unstable plant under a zero gain with ``on_divergence=policy``."""
    return start_loop(
        'diverge_' + policy,
        plant=dict(UNSTABLE, model='linear', W=[1e-4, 0.0, 0.0, 1e-4], x0=X0, seed=41,
                   **dict({'mode': 'lockstep'}, **plant), input_timeout_s=10.0,
                   divergence_bound=BOUND, on_divergence=policy),
        controller={'K': [0.0, 0.0], 'V': [0.0], 'seed': 42},
        designer=dict(UNSTABLE, model='linear', persist_every=0),
        probe=Probe, designer_last=True)


def divergence_lines(log):
    """Return the log lines that report a divergence."""
    return [line for line in log.splitlines() if re.search(DIVERGED_LOG, line)]


@pytest.fixture(scope='class')
def halt_run(start_loop):
    """Let the unstable plant diverge with ``on_divergence=halt``; record what was seen."""
    loop = divergence_loop(start_loop, 'halt')
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('halted')
                  == 'true', 60.0, 'the plant to halt')
    run = {'loop': loop, 'first': loop.diagnostics('dc_plant')}
    time.sleep(1.0)
    run['second'] = loop.diagnostics('dc_plant')
    run['log'] = loop.process('plant').log_text()
    return run


class TestDivergenceHalt:
    """A diverging plant with on_divergence=halt: reported once, flagged, stopped."""

    def test_detected_and_halted(self, halt_run):
        first, second = halt_run['first'], halt_run['second']
        assert first['diverged'] == second['diverged'] == 'true'
        assert first['halted'] == 'true' and first['divergences'] == '1'
        assert first['step'] == second['step'], 'the plant stepped after halting'
        assert float(first['max_abs_x']) >= BOUND

    def test_reported_once(self, halt_run):
        lines = divergence_lines(halt_run['log'])
        assert len(lines) == 1 and 'halted' in lines[0], lines

    def test_no_diverged_state_published(self, halt_run):
        steps, X, _ = halt_run['loop'].probe.node_states()
        halted_at = counter(halt_run['first'], 'step')
        # States 0 .. halted_at - 1 were published, the diverged one (halted_at) was not.
        assert steps == list(range(halted_at)), (steps[:5], steps[-5:], halted_at)
        assert np.all(np.isfinite(X)) and np.max(np.abs(X)) < BOUND
        assert halt_run['loop'].probe.non_finite_from_nodes() == []


@pytest.fixture(scope='class')
def reset_run(start_loop):
    """Let the unstable plant diverge again and again with ``on_divergence=reset``."""
    # Realtime, not lockstep: the probe must see every state to count the resets, and a
    # full-speed loop outruns a reader starved on a loaded machine (the plant's writer keeps
    # the newest 1000). At RESET_RATE_HZ the probe may lag seconds without losing one.
    loop = divergence_loop(start_loop, 'reset', max_steps=RESET_MAX_STEPS, mode='realtime',
                           rate_hz=RESET_RATE_HZ)
    loop.wait_for(lambda: (loop.observer.diagnostics('dc_plant') or {}).get('finished')
                  == 'true', 90.0, 'the plant to reach max_steps')
    run = {'loop': loop, 'final': loop.diagnostics('dc_plant')}
    # The probe may lag the plant on a loaded machine: its record is complete once it has
    # the state of max_steps (or the one beyond, after a reset at the end).
    loop.wait_for(lambda: max(loop.probe.node_states()[0] or [0]) >= RESET_MAX_STEPS, 60.0,
                  'the probe to receive the last state')
    run['log'] = loop.process('plant').log_text()
    return run


class TestDivergenceReset:
    """A diverging plant with on_divergence=reset: reported once, restarted from x0."""

    def test_detected_and_restarted(self, reset_run):
        final = reset_run['final']
        assert final['diverged'] == 'true' and final['halted'] == 'false'
        # A divergence reset skips a step number, so the last step may be one beyond.
        assert int(final['step']) in (RESET_MAX_STEPS, RESET_MAX_STEPS + 1), final
        assert int(final['divergences']) >= 10, final

    def test_reported_once(self, reset_run):
        assert len(divergence_lines(reset_run['log'])) == 1

    def test_state_back_to_x0_after_each_divergence(self, reset_run):
        steps, X, efforts = reset_run['loop'].probe.node_states()
        gaps = [i for i in range(1, len(steps)) if steps[i] != steps[i - 1] + 1]
        assert len(gaps) == int(reset_run['final']['divergences'])
        for i in gaps:
            assert steps[i] == steps[i - 1] + 2, 'one step number skipped per reset'
            assert list(X[i]) == X0 and efforts[i] == (), (steps[i], X[i], efforts[i])
        assert np.all(np.isfinite(X)) and np.max(np.abs(X)) < BOUND
        assert reset_run['loop'].probe.non_finite_from_nodes() == []
