#!/usr/bin/env python3
r"""
The supervisor on a nonlinear plant, offline: does a revert keep the stated bound.

Each run simulates the loop with the controller's pure supervisor
(:mod:`dc_controller.supervisor`, configured through :func:`dc_controller.config.
controller_config` with its defaults: ``supervise_state_bound`` 100, ``supervise_margin`` 0.5,
``supervise_steps`` 1000, ``supervise_horizon`` 30), the plant's noise-free step named as
``supervise_model``, and the plant (``--model``) with its own noise (``W`` on the state, ``V``
exploration noise on the input):

- ``paper_example`` (the default): ``dc_plant.model.models.PaperExample``, ``W = diag(.2,
  .1)``, ``V = .05``; held gain ``K_held = [-0.1, -2.0]``, bad gains ``[0, 3]``, ``[2, 2]``,
  ``[0.5, 1.5]``; the plant halts when ``max |x_i|`` reaches its ``divergence_bound`` (100);
- ``mujoco_cartpole``: the engine's cart-pole (``dc_plant.model.mujoco_plant:
  MujocoCartpole``, its noise, ``V = 1`` N); held gain the Riccati gain ``K_r`` of its
  linearisation at the keyframe (:func:`dc_designer.core.identification.origin_riccati_gain`),
  bad gains ``0`` (the motor off), ``-K_r`` (a sign error) and ``K_r`` with the cart's two
  entries negated; the plant
  halts when a state leaves its failure set (cart 1 m, pole 0.5 rad); the supervisor's
  sizes are in units of the bound, ``100 phi(x)`` (the model's ``state_limits``), so it
  triggers at half of each limit.

1. the controller starts from the held gain (``--held``), which is then pushed again as a
   new gain and lasts its 1000 steps of probation (it holds);
2. 100 steps later a bad gain is switched in;
3. the run goes on for ``--after`` steps, or ends when the plant halts.

The paper's ``K0 = [-0.1, -1.0]`` (``--held -0.1 -1.0``) is not a good held gain under the
paper's noise: alone, with no switch at all, it lets the plant halt in some runs (its region of
attraction is small in ``x1``: along ``x2 ~ -0.09 x1`` the ``0.25 x2^2`` term outgrows the
``0.98`` decay of ``x1`` beyond ``x1 ~ 15``); ``--held-only`` measures that.

Per run it records whether the bad gain was reverted (and when, and why), the largest
``|x_i|`` of the whole run, the largest fraction of the way to failure ``phi(x)``
(:meth:`dc_common.failure.FailureSet.fraction`; 1 on the failure set's boundary) and whether
the plant halted. ``--no-model`` runs the supervisor without ``supervise_model`` (the state
rule alone, the defect of issue 26 item 6).

Run from a sourced workspace::

    python tools/supervisor_study.py --json docs/results/data/supervisor_nonlinear.json
    python tools/supervisor_study.py --model mujoco_cartpole \
        --json docs/results/data/supervisor_mujoco_cartpole.json
"""

import argparse
import json
import platform
import sys
import time

from dc_common.failure import FailureSet
from dc_controller.config import controller_config
from dc_controller.supervisor import Supervisor
from dc_designer.core.identification import origin_riccati_gain
from dc_plant.config import PLANT_PARAMETERS
from dc_plant.model.models import make_model
from dc_plant.model.mujoco_plant import builtin_class_name
import numpy as np

HOLD_STEPS = 1000  # the default supervise_steps: the held gain's probation
SETTLE_STEPS = 100  # steps under the held gain before the bad gain
DIVERGENCE_BOUND = {spec.name: spec.default for spec in PLANT_PARAMETERS}['divergence_bound']


def paper_study():
    """Return the paper example's held gain, bad gains and step model."""
    return {'held': [[-0.1, -2.0]], 'bad': ([[0.0, 3.0]], [[2.0, 2.0]], [[0.5, 1.5]]),
            'model': 'dc_plant.model.models:PaperExample'}


def cartpole_study():
    """Return the MuJoCo cart-pole's held gain (its Riccati gain), bad gains and step model."""
    K = origin_riccati_gain(make_model('mujoco_cartpole'))
    return {'held': K.tolist(),
            'bad': (np.zeros_like(K).tolist(), (-K).tolist(), (K * [-1, 1, -1, 1]).tolist()),
            'model': builtin_class_name('mujoco_cartpole')}


STUDIES = {'paper_example': paper_study, 'mujoco_cartpole': cartpole_study}


def run_once(model_name, held_gain, bad_gain, seed, after, step_model, horizon=30):
    """Simulate one run; return its record (a dict). ``step_model`` None: the state rule."""
    plant = make_model(model_name)
    values = {'supervise': True, 'supervise_horizon': horizon}
    if step_model:
        values['supervise_model'] = step_model
    values.update(n_x=plant.n_x, n_u=plant.n_u, K=np.ravel(held_gain).tolist())
    config = controller_config(values).supervisor
    # The actuators' range (the MuJoCo plant clamps ctrl to it) bounds the predicted inputs.
    bounds = [np.atleast_1d(np.asarray(getattr(plant, key, np.nan), dtype=float))
              for key in ('u_min', 'u_max')]
    limited = all(np.isfinite(b).any() for b in bounds)
    sup = Supervisor(config, held_gain, input_limits=bounds if limited else None)
    failure = FailureSet.of_model(plant, DIVERGENCE_BOUND)
    rng = np.random.default_rng(seed)
    w_factor = np.linalg.cholesky(plant.W)
    v_factor = np.linalg.cholesky(plant.V)
    x = np.zeros(plant.n_x)
    gain, version = np.array(held_gain), 0
    record = {'seed': seed, 'bad_gain': None if bad_gain is None else bad_gain[0],
              'held_gain_held': False, 'reverted': False,
              'revert_steps_after_switch': None, 'reason': None, 'halted': False,
              'halted_step': None, 'max_abs_x': 0.0, 'max_abs_x_after_switch': 0.0,
              'max_failure_fraction': 0.0, 'max_failure_fraction_after_switch': 0.0,
              'held_gain_probation_reverts': 0}
    switch = HOLD_STEPS + SETTLE_STEPS
    for k in range(switch + after):
        if k == 0 or (k == switch and bad_gain is not None):
            gain = np.array(held_gain if k == 0 else bad_gain)
            version += 1
            sup.on_switch(version, gain)
        size = float(np.max(np.abs(x)))
        fraction = float(failure.fraction(x))
        record['max_abs_x'] = max(record['max_abs_x'], size)
        record['max_failure_fraction'] = max(record['max_failure_fraction'], fraction)
        if k >= switch:
            record['max_abs_x_after_switch'] = max(record['max_abs_x_after_switch'], size)
            record['max_failure_fraction_after_switch'] = max(
                record['max_failure_fraction_after_switch'], fraction)
        if failure.failed(x):
            record['halted'], record['halted_step'] = True, k
            break
        event = sup.check(x, k)
        if event is not None:
            version += 1
            sup.reverted(event, version)
            gain = np.array(event.restored_gain)
            if k >= switch:
                record['reverted'] = True
                record['revert_steps_after_switch'] = k - switch
                record['reason'] = event.reason
            else:
                record['held_gain_probation_reverts'] += 1
        u = gain @ x + v_factor @ rng.standard_normal(plant.n_u)
        held = sup.record(x, u, gain, version, k)
        if held is not None and k < switch:
            record['held_gain_held'] = True
        x = plant.step(x, u, w_factor @ rng.standard_normal(plant.n_x))
    return record


def summary(records):
    """Return the per-gain row of the table."""
    return {
        'runs': len(records),
        'held_gain_held': sum(r['held_gain_held'] for r in records),
        'reverted': sum(r['reverted'] for r in records),
        'halted': sum(r['halted'] for r in records),
        'past_bound': sum(r['max_abs_x'] >= DIVERGENCE_BOUND for r in records),
        'max_abs_x': max(r['max_abs_x'] for r in records),
        'max_failure_fraction': max(r['max_failure_fraction'] for r in records),
        'max_failure_fraction_after_switch': max(r['max_failure_fraction_after_switch']
                                                 for r in records),
        'max_abs_x_after_switch': max(r['max_abs_x_after_switch'] for r in records),
        'revert_steps_after_switch': sorted({r['revert_steps_after_switch'] for r in records
                                             if r['reverted']}),
    }


def main():
    """Run the study; print the table; write the JSON."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--runs', type=int, default=20, help='runs per bad gain (20)')
    parser.add_argument('--after', type=int, default=300,
                        help='steps after the switch (300)')
    parser.add_argument('--no-model', action='store_true',
                        help='no supervise_model: the state rule alone')
    parser.add_argument('--model', choices=sorted(STUDIES), default='paper_example',
                        help='the plant (default paper_example)')
    parser.add_argument('--held', type=float, nargs='+',
                        help="the good gain that holds, row-major (default: the model's)")
    parser.add_argument('--held-only', action='store_true',
                        help='no bad gain: the held gain alone for as many steps')
    parser.add_argument('--horizon', type=int, default=30,
                        help='supervise_horizon (default 30, the default)')
    parser.add_argument('--json', help='write the records and the table here')
    args = parser.parse_args()
    started = time.perf_counter()
    study = STUDIES[args.model]()
    plant = make_model(args.model)
    held = study['held'] if args.held is None else \
        np.reshape(args.held, (plant.n_u, plant.n_x)).tolist()
    step_model = None if args.no_model else study['model']
    rows, records = [], []
    for index, bad in enumerate((None,) if args.held_only else study['bad']):
        runs = [run_once(args.model, held, bad, 1000 * index + seed, args.after, step_model,
                         args.horizon)
                for seed in range(args.runs)]
        records += runs
        rows.append(dict(summary(runs), bad_gain=None if bad is None else bad[0]))
        print('bad gain %s: %d of %d reverted, %d halted' % (
            rows[-1]['bad_gain'], rows[-1]['reverted'], len(runs), rows[-1]['halted']),
            file=sys.stderr, flush=True)
    elapsed = time.perf_counter() - started
    failure = FailureSet.of_model(plant, DIVERGENCE_BOUND)
    print('%s: supervisor state bound 100, margin 0.5, steps 1000, horizon %d, model %s; '
          'held gain %s; the plant halts on %s' % (
              args.model, args.horizon, step_model or 'none', held[0], failure.describe()))
    print('| bad gain | runs | held gain held | reverted | largest max abs(x_i) | largest '
          'phi(x) | plant halted | steps switch -> revert |')
    print('|---|---|---|---|---|---|---|---|')
    for row in rows:
        steps = row['revert_steps_after_switch']
        print('| `%s` | %d | %d | %d | %.2f | %.3f | %d | %s |'
              % (['%.4g' % v for v in row['bad_gain']] if row['bad_gain'] else None,
                 row['runs'], row['held_gain_held'], row['reverted'], row['max_abs_x'],
                 row['max_failure_fraction'], row['halted'],
                 '%d-%d' % (steps[0], steps[-1]) if steps else '-'))
    print('%.1f s' % elapsed)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'plant': args.model, 'model': step_model, 'held_gain': held[0],
                       'state_bound': 100.0, 'margin': 0.5, 'horizon': args.horizon,
                       'hold_steps': HOLD_STEPS,
                       'settle_steps': SETTLE_STEPS, 'after_steps': args.after,
                       'divergence_bound': DIVERGENCE_BOUND,
                       'failure_set': failure.describe(), 'rows': rows,
                       'records': records, 'seconds': elapsed,
                       'python': platform.python_version()}, handle, indent=1)
            handle.write('\n')


if __name__ == '__main__':
    main()
