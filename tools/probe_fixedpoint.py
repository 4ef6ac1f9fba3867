"""
Probe the ``fixedpoint`` relaxation on the first trials of the paper's protocol.

For each slack penalty given, runs the first ``--trials`` trials of ``reproduce --mode
fixedpoint`` (the same grids, design seeds and evaluation noise, one formulation) in
``--workers`` processes and prints a row: stable trials, trials without a design, median
cost of the stable ones, the final gains' validations (rollouts diverged, how many are a
basis at ``max_divergence``), the rounds run, and the time. The
measurement behind the constants of ``dc_designer.core.relaxations.fixedpoint`` (the
penalty is the design's ``soft_penalty``); the 1000-trial figures come from ``reproduce``.

Usage: ``python tools/probe_fixedpoint.py --trials 60 --penalties 100,1000,10000,100000``
"""

import argparse
import dataclasses
import time

from dc_designer.core.full_design import design_from_data
from dc_designer.experiments import protocol
from dc_designer.experiments.parallel import run_tasks
from dc_plant.model.models import make_model
import numpy as np


def run_trials(penalty, formulation, trials):
    """
    Return ``(stable, no_design, costs, diverged, rounds, validated)`` of ``trials``.

    The design is ``reproduce``'s (same grid, same design seed, same evaluation noise);
    ``diverged`` are the final gains' validation rollouts that diverged (of 300), ``rounds``
    the rounds run, ``validated`` how many gains have ``basis: validation``.
    """
    model = make_model('paper_example')
    gamma = 10.0 if formulation == 'dc' else 0.0
    stable, no_design, costs, scopes, rounds, validated = 0, 0, [], [], [], 0
    for trial in trials:
        X, U = protocol.sample_grid(model, 0, trial)
        config = dataclasses.replace(protocol.project_config(
            'fixedpoint', formulation, gamma, protocol.design_seed(0, trial)),
            soft_penalty=float(penalty))
        result = design_from_data(X, U, model, config)
        # No fixedpoint report when the strict design already had a gain: no rounds ran.
        fixedpoint = getattr(result.relaxation_report, 'fixedpoint', None) or {}
        rounds.append(len(fixedpoint.get('rounds', [])))
        if not result.has_gain:
            no_design += 1
            continue
        scopes.append(result.validation.diverged if result.validation is not None else -1)
        validated += int(result.basis == 'validation')
        run = protocol.simulate_gains(model, np.asarray(result.K)[None],
                                      protocol.trial_rng(0, trial, 1))
        verdict, strictly = protocol.closed_loop_verdicts(run)
        stable += int(verdict[0])
        if strictly[0]:
            costs.append(float(run.cost[0]))
    return stable, no_design, costs, scopes, rounds, validated


def main():
    """Run the probe and print one row per penalty."""
    parser = argparse.ArgumentParser(description=__doc__.split('\n')[1])
    parser.add_argument('--trials', type=int, default=60)
    parser.add_argument('--penalties', default='100,1000,10000,100000')
    parser.add_argument('--formulation', choices=('robust', 'dc'), default='dc')
    parser.add_argument('--workers', type=int, default=2)
    args = parser.parse_args()
    print('penalty  stable  no design  median cost  validation diverged (median, max)  '
          'a basis  rounds (median, max)  time')
    for penalty in [float(text) for text in args.penalties.split(',')]:
        started = time.perf_counter()
        chunks = [range(start, args.trials, args.workers) for start in range(args.workers)]
        parts = run_tasks(run_trials, [(penalty, args.formulation, chunk) for chunk in chunks],
                          workers=args.workers)
        stable = sum(part[0] for part in parts)
        no_design = sum(part[1] for part in parts)
        costs = [cost for part in parts for cost in part[2]]
        scopes = [count for part in parts for count in part[3]] or [0]
        validated = sum(part[5] for part in parts)
        rounds = [count for part in parts for count in part[4]]
        print('%7g  %3d/%d  %9d  %11.3f  %25d (%d)  %7d  %13d (%d)  %4.0f s'
              % (penalty, stable, args.trials, no_design,
                 np.median(costs) if costs else float('nan'), np.median(scopes),
                 max(scopes), validated, np.median(rounds), max(rounds),
                 time.perf_counter() - started), flush=True)


if __name__ == '__main__':
    main()
