#!/usr/bin/env python3
"""
The supervisor on the paper's nonlinear example, offline: does a revert keep the stated bound.

Each run simulates the loop with the controller's pure supervisor
(:mod:`dc_controller.supervisor`, configured through :func:`dc_controller.config.
controller_config` with its defaults: ``supervise_state_bound`` 100, ``supervise_margin`` 0.5,
``supervise_steps`` 1000, ``supervise_horizon`` 30) and the plant
``dc_plant.model.models.PaperExample`` with the paper's noise (``W = diag(.2, .1)`` on the
state, ``V = .05`` exploration noise on the input):

1. the controller starts from a good gain (``--held``, default ``K_held = [-0.1, -2.0]``),
   which is then pushed again as a new gain and lasts its 1000 steps of probation (it holds);
2. 100 steps later a bad gain is switched in (``[0, 3]``, ``[2, 2]`` or ``[0.5, 1.5]``);
3. the run goes on for ``--after`` steps, or ends when the plant halts: ``max |x_i|`` reaches
   the plant's ``divergence_bound`` (its default, 100).

The paper's ``K0 = [-0.1, -1.0]`` (``--held -0.1 -1.0``) is not a good held gain under the
paper's noise: alone, with no switch at all, it lets the plant halt in some runs (its region of
attraction is small in ``x1``: along ``x2 ~ -0.09 x1`` the ``0.25 x2^2`` term outgrows the
``0.98`` decay of ``x1`` beyond ``x1 ~ 15``); ``--held-only`` measures that.

Per run it records whether the bad gain was reverted (and when, and why), the largest
``|x_i|`` of the whole run and whether the plant halted. ``--no-model`` runs the supervisor
without ``supervise_model`` (the state rule alone, the defect of issue 26 item 6).

Run from a sourced workspace::

    python tools/supervisor_study.py --json docs/results/data/supervisor_nonlinear.json
"""

import argparse
import json
import platform
import time

from dc_controller.config import controller_config
from dc_controller.supervisor import Supervisor
from dc_plant.config import PLANT_PARAMETERS
from dc_plant.model.models import PaperExample
import numpy as np

K_HELD = [-0.1, -2.0]
BAD_GAINS = ([[0.0, 3.0]], [[2.0, 2.0]], [[0.5, 1.5]])
MODEL = 'dc_plant.model.models:PaperExample'
HOLD_STEPS = 1000  # the default supervise_steps: the held gain's probation
SETTLE_STEPS = 100  # steps under the held gain before the bad gain
DIVERGENCE_BOUND = {spec.name: spec.default for spec in PLANT_PARAMETERS}['divergence_bound']


def run_once(held_gain, bad_gain, seed, after, use_model, horizon=30):
    """Simulate one run; return its record (a dict)."""
    plant = PaperExample()
    values = {'supervise': True, 'supervise_horizon': horizon}
    if use_model:
        values['supervise_model'] = MODEL
    config = controller_config(values).supervisor
    sup = Supervisor(config, held_gain)
    rng = np.random.default_rng(seed)
    w_factor = np.linalg.cholesky(plant.W)
    v_sigma = float(np.sqrt(plant.V[0, 0]))
    x = np.zeros(2)
    gain, version = np.array(held_gain), 0
    record = {'seed': seed, 'bad_gain': None if bad_gain is None else bad_gain[0],
              'held_gain_held': False, 'reverted': False,
              'revert_steps_after_switch': None, 'reason': None, 'halted': False,
              'halted_step': None, 'max_abs_x': 0.0, 'max_abs_x_after_switch': 0.0,
              'held_gain_probation_reverts': 0}
    switch = HOLD_STEPS + SETTLE_STEPS
    for k in range(switch + after):
        if k == 0 or (k == switch and bad_gain is not None):
            gain = np.array(held_gain if k == 0 else bad_gain)
            version += 1
            sup.on_switch(version, gain)
        size = float(np.max(np.abs(x)))
        record['max_abs_x'] = max(record['max_abs_x'], size)
        if k >= switch:
            record['max_abs_x_after_switch'] = max(record['max_abs_x_after_switch'], size)
        if size >= DIVERGENCE_BOUND:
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
        u = gain @ x + v_sigma * rng.standard_normal(1)
        held = sup.record(x, u, gain, version, k)
        if held is not None and k < switch:
            record['held_gain_held'] = True
        x = plant.step(x, u, w_factor @ rng.standard_normal(2))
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
    parser.add_argument('--held', type=float, nargs=2, default=K_HELD,
                        help='the good gain that holds (default %s)' % K_HELD)
    parser.add_argument('--held-only', action='store_true',
                        help='no bad gain: the held gain alone for as many steps')
    parser.add_argument('--horizon', type=int, default=30,
                        help='supervise_horizon (default 30, the default)')
    parser.add_argument('--json', help='write the records and the table here')
    args = parser.parse_args()
    started = time.perf_counter()
    rows, records = [], []
    held = [list(args.held)]
    for index, bad in enumerate((None,) if args.held_only else BAD_GAINS):
        runs = [run_once(held, bad, 1000 * index + seed, args.after, not args.no_model,
                         args.horizon)
                for seed in range(args.runs)]
        records += runs
        rows.append(dict(summary(runs), bad_gain=None if bad is None else bad[0]))
    elapsed = time.perf_counter() - started
    print('supervisor: state bound 100, margin 0.5, steps 1000, horizon %d, model %s; '
          'held gain %s' % (args.horizon, 'none' if args.no_model else MODEL, held[0]))
    print('| bad gain | runs | held gain held | reverted | largest max abs(x_i) | '
          'plant halted (abs(x_i) >= %g) | steps switch -> revert |' % DIVERGENCE_BOUND)
    print('|---|---|---|---|---|---|---|')
    for row in rows:
        steps = row['revert_steps_after_switch']
        print('| `%s` | %d | %d | %d | %.2f | %d | %s |'
              % (row['bad_gain'], row['runs'], row['held_gain_held'], row['reverted'],
                 row['max_abs_x'], row['halted'],
                 '%d-%d' % (steps[0], steps[-1]) if steps else '-'))
    print('%.1f s' % elapsed)
    if args.json:
        with open(args.json, 'w') as handle:
            json.dump({'model': None if args.no_model else MODEL, 'held_gain': held[0],
                       'state_bound': 100.0, 'margin': 0.5, 'horizon': args.horizon,
                       'hold_steps': HOLD_STEPS,
                       'settle_steps': SETTLE_STEPS, 'after_steps': args.after,
                       'divergence_bound': DIVERGENCE_BOUND, 'rows': rows,
                       'records': records, 'seconds': elapsed,
                       'python': platform.python_version()}, handle, indent=1)
            handle.write('\n')


if __name__ == '__main__':
    main()
