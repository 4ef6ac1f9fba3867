"""
``iterate``: the iterative redesign loop, offline, on the true plant.

Usage::

    ros2 run dc_designer iterate [--seeds 20] [--redesigns 20] [--steps 500]
        [--k0 0,0] [--gamma 10] [--relax trim] [--formulation dc] [--window 0]
        [--model paper_example | --model linear --A a11,a12,.. --B b11,..]
        [--seed 0] [--workers 1] [--json FILE] [--plot FILE.png]
        [--accept none|simulate] [--accept-rollouts 300] [--accept-horizon 1000]
        [--max-divergence 0.02] [--publish-unproven] [--offset zero|two_stage]
        [--yardstick-k K] [--yardstick-cost C] [--no-progress]

Each seed runs one closed loop from ``x0 = 0`` under ``K0``: a block of ``steps`` steps of
the plant (with its ``W`` and ``V`` noise), then a redesign from the recorded ``(x_k, u_k)``
(the newest ``window`` pairs, 0 = all) with the designer node's own redesign
(:func:`dc_designer.core.redesign.run_redesign`), and so on for ``redesigns`` redesigns;
the plant never restarts. A new gain is applied by the designer node's publish rule
(:func:`dc_designer.core.redesign.publish_decision`): a certified design's gain, or a gain
whose validation bounds its divergence probability by ``--max-divergence``, or, with
``--publish-unproven``, any returned gain; with ``--accept simulate`` only the step towards
it that passes the node's acceptance test (the gain in force fitted to the pairs recorded
under it, as the node does; rollouts on the model from the newest of those states, noise
seeded apart from the plant's) and is validated on fresh rollouts. ``--baseline ce`` (or
``ce_once``) applies the certainty-equivalence gain instead of a design, with no publish
rule; with ``--accept simulate`` through the same acceptance test. With ``--offset
two_stage`` the applied policy is the node's affine one, ``u = K x + u_bar + v``, with stage
two's ``u_bar`` when its guard kept one (else ``u_bar = 0``). A refusal keeps the policy
in force and is counted; each redesign's record says the basis it was applied on. A seed whose
state fails (:mod:`dc_common.failure`: ``|x|_inf`` reaches 100, a state passes the model's
``state_limits``, or a state is not finite) has diverged: it stops there and its remaining
blocks cost ``inf``; the final gains' evaluation counts the same failures.

Every seed draws its noise from ``np.random.SeedSequence([seed, seed_index])``, so the
numbers do not depend on ``--workers``. Progress goes to stderr: a bar on a terminal, else a
line per finished block (one per seed on Dask), none with ``--no-progress``. The summary
counts the redesigns applied, by their basis (``none``: the baseline's, applied with none),
apart from those refused. Exit status 0, 1 when a worker fails, 2 on bad
options, 130 when interrupted.
"""

import argparse
from dataclasses import asdict, dataclass, field
import sys
import time

from dc_common.failure import DEFAULT_DIVERGENCE_BOUND
from dc_designer.core.acceptance import ACCEPT_MODES, AcceptanceConfig
from dc_designer.core.affine import check_offset_mode, OFFSET_MODES
from dc_designer.core.config import DesignConfig, VARIANTS, VERTICES
from dc_designer.core.design import learned_model_of_data
from dc_designer.core.identification import certainty_equivalence_gain
from dc_designer.core.redesign import (accepted_step, designer_acceptance, FittedGain,
                                       RedesignOutcome, run_redesign)
from dc_designer.core.relaxations import relaxation_names
from dc_designer.core.results import SKIPPED
from dc_designer.core.sdp import backend_names
from dc_designer.core.sdp.spec import FORMULATIONS
from dc_designer.experiments.arguments import (add_model_arguments, integer,
                                               join_negative_lists, model_from_arguments,
                                               MODEL_LIST_OPTIONS, number, number_list)
from dc_designer.experiments.parallel import report_progress, run_tasks
from dc_designer.experiments.plots import plot_iterate
from dc_designer.experiments.progress import Progress
from dc_designer.experiments.scheduler import scheduler_address, SCHEDULER_ENV, SchedulerError
from dc_designer.recording.datafiles import save_json
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

# The divergence bound of every simulated closed loop; with the model's own state_limits
# it is the failure set (dc_common.failure).
DIVERGENCE_BOUND = DEFAULT_DIVERGENCE_BOUND
# The yardstick (docs/numerics.md) for the paper's example (``python tools/yardstick.py``:
# 1000 trials of 500 steps, seed 0); quoted, not recomputed.
BASELINES = ('none', 'ce', 'ce_once')
YARDSTICK_K = (-0.1026, -1.7815)
YARDSTICK_COST = 7.165
TARGET_TOLERANCE = 0.10
LIST_OPTIONS = ('--k0', '--yardstick-k') + MODEL_LIST_OPTIONS
DIVERGED_HANDLING = (
    'cost_median_by_redesign, cost_p10_by_redesign and cost_p90_by_redesign count a seed '
    'that has diverged (in that block or earlier) as cost inf, written as null when the '
    'statistic itself is inf; cost_median_survivors_by_redesign is the median over the '
    'seeds still finite at the end of that block (null if none).')


@dataclass(frozen=True)
class IterateSettings:
    """
    Options of one run (picklable: it travels to the worker processes).

    Attributes
    ----------
    model_name : str
        ``'paper_example'`` or ``'linear'``.
    model_params : dict
        ``make_model`` arguments (``A``, ``B`` as nested lists for ``linear``).
    k0 : list
        Initial gain, ``n_u`` rows of ``n_x``.
    seeds, redesigns, steps : int
        Closed loops, redesigns per loop, steps per block (``redesigns + 1`` blocks).
    gamma, formulation, relax, variant, backend :
        The :class:`~dc_designer.core.config.DesignConfig` fields.
    window : int
        Newest recorded pairs each redesign sees (0 = all).
    seed : int
        Base seed; seed ``i`` uses ``SeedSequence([seed, i])``.
    accept : {'none', 'simulate'}
        ``'simulate'``: a designed gain is applied only through the designer node's
        acceptance test (:func:`dc_designer.core.redesign.designer_acceptance`; its rollouts
        seeded by ``SeedSequence([seed, i, 1, redesign])``, apart from the plant's noise).
    accept_rollouts, accept_horizon : int
        Its rollouts and their length.
    max_divergence : float
        The validation bound that makes a basis (the node's ``max_divergence``).
    publish_unproven : bool
        Apply a gain with no basis too (the node's ``publish_unproven``).
    vertices : {'jacobians', 'learned'}
        The design's candidate models: the plant model's Jacobians, or a model learned at
        each redesign from the loop's recorded transitions (the plant model then only
        simulates the plant; the design gets its ``Q``, ``R``, ``V`` as settings).
    baseline : {'none', 'ce', 'ce_once'}
        ``'ce'``: instead of the SDP design, each redesign applies the certainty-equivalence
        gain (one global linear least-squares model of the recorded transitions and its
        Riccati gain; no hull, no regulariser, no publish rule), re-fitted every time;
        ``'ce_once'``: only the first redesign does, the gain then stays. With
        ``accept='simulate'`` the gain passes the same acceptance test as a design's
        (applied only as the step it takes; a refusal keeps the gain in force).
    offset : {'zero', 'two_stage'}
        The node's ``offset``: ``'two_stage'`` applies stage two's ``u_bar`` with each gain
        it applies (:func:`dc_designer.core.redesign.run_redesign`).

    """

    model_name: str = 'paper_example'
    model_params: dict = field(default_factory=dict)
    k0: list = field(default_factory=lambda: [[0.0, 0.0]])
    seeds: int = 20
    redesigns: int = 20
    steps: int = 500
    gamma: float = 10.0
    formulation: str = 'dc'
    relax: str = 'trim'
    variant: str = 'paper'
    backend: str = 'clarabel'
    window: int = 0
    seed: int = 0
    accept: str = 'none'
    accept_rollouts: int = AcceptanceConfig.rollouts
    accept_horizon: int = AcceptanceConfig.horizon
    max_divergence: float = DesignConfig.max_divergence
    publish_unproven: bool = False
    vertices: str = 'jacobians'
    baseline: str = 'none'
    offset: str = 'zero'

    def design_config(self):
        """Return the design settings of every redesign."""
        weights = {}
        if self.vertices == 'learned':
            model = self.model()
            weights = {'Q': model.Q, 'R': model.R, 'V': model.V}
        return DesignConfig(formulation=self.formulation, gamma=self.gamma, relax=self.relax,
                            variant=self.variant, backend=self.backend,
                            max_divergence=self.max_divergence, vertices=self.vertices,
                            **weights)

    def acceptance(self):
        """Return the acceptance test of every redesign (``None`` without one)."""
        if self.accept not in ACCEPT_MODES:
            raise ValueError('accept: expected one of %s but found %r'
                             % (', '.join(ACCEPT_MODES), self.accept))
        if self.accept == 'none':
            return None
        return designer_acceptance(self.accept_rollouts, self.accept_horizon)

    def model(self):
        """Build the plant (and design) model."""
        return make_model(self.model_name, **self.model_params)


@dataclass(frozen=True)
class SeedOutcome:
    """
    One closed loop's history.

    Attributes
    ----------
    index : int
        Seed index.
    cost_path : list of float
        Mean ``x'Qx + u'Ru`` of each block (``inf`` from the divergence on).
    K_path : list
        Gain in force in each block (``None`` after the divergence block).
    u_bar_path : list
        The policy's ``u_bar`` in force in each block (zeros: linear; ``None`` after the
        divergence block).
    diverged_block : int or None
        Block in which the state left the bound.
    designs : list of dict
        Per redesign: ``status``, ``has_gain``, ``reason``, ``certified_scope``,
        ``discarded``, ``n_samples``, ``applied``, ``basis`` (what it was applied on, or
        ``'none'``), with an acceptance test ``accept`` (the test's record, with the fitted
        gain in force's pairs) and, where stage two ran, ``offset`` (its record).
    design_times_s : list of float
        Wall time of each redesign (kept apart and not compared: it is the only
        non-reproducible output).

    """

    index: int
    cost_path: list
    K_path: list
    u_bar_path: list
    diverged_block: object
    designs: list
    design_times_s: list = field(compare=False)


def seed_rng(base_seed, index):
    """Return seed ``index``'s generator: ``SeedSequence([base_seed, index])``."""
    return np.random.default_rng(np.random.SeedSequence([int(base_seed), int(index)]))


def redesign_seed(base_seed, index, block):
    """Return the seed of seed ``index``'s redesign after ``block``: apart from its noise."""
    return int(np.random.SeedSequence([int(base_seed), int(index), 1, int(block)])
               .generate_state(1)[0])


def loop_redesign(settings, model, config, acceptance, X, U, X_next, pairs_under_gain, seed):
    """
    Return the designer node's reply to one block's recorded data.

    The node's redesign (:func:`dc_designer.core.redesign.run_redesign`) with the run's
    settings: ``config`` and ``acceptance`` (:meth:`IterateSettings.design_config`,
    :meth:`IterateSettings.acceptance`), the gain in force fitted to the pairs recorded
    under it (``pairs_under_gain``, ``None``: all), ``seed`` seeding the test and stage two.

    Returns
    -------
    RedesignReply

    """
    return run_redesign(X, U, model, config, incumbent=FittedGain(pairs_under_gain),
                        acceptance=acceptance, seed=seed, X_next=X_next,
                        publish_unproven=settings.publish_unproven, offset=settings.offset)


def design_record(reply):
    """Return the record of a redesign (:class:`SeedOutcome`) of its reply."""
    outcome = reply.outcome
    design = outcome.design
    record = {'status': design.status, 'has_gain': bool(design.has_gain),
              'reason': design.reason, 'certified_scope': design.certified_scope,
              'discarded': int(design.discarded), 'n_samples': int(design.n_samples)}
    if design.learned_model is not None:
        record['learned_model'] = {key: design.learned_model[key] for key in
                                   ('degree', 'validation_rmse', 'n_transitions')}
    if outcome.tested:
        record['accept'] = outcome.acceptance_record()
    if reply.offset is not None:
        record['offset'] = reply.offset.to_json_dict()
    decision = reply.publish_basis
    record['applied'] = decision is not None
    record['basis'] = decision or 'none'
    return record


def _redesign(settings, model, config, acceptance, X, U, X_next, pairs_under_gain, seed):
    """
    Run :func:`loop_redesign`; a crash of the core is a refusal, never an escaping exception.

    Returns
    -------
    reply : RedesignReply or None
        ``None`` when the core raised.
    record : dict
        See :class:`SeedOutcome`.
    elapsed : float
        Seconds of the design, the test and stage two.

    """
    try:
        reply = loop_redesign(settings, model, config, acceptance, X, U, X_next,
                              pairs_under_gain, seed)
    except Exception as error:  # noqa: B902 - any failure of the solver stack is a refusal
        return None, {'status': 'solver_error', 'has_gain': False,
                      'reason': '%s: %s' % (type(error).__name__, error),
                      'certified_scope': 'none', 'discarded': 0, 'n_samples': len(X),
                      'applied': False, 'basis': 'none'}, 0.0
    return reply, design_record(reply), reply.elapsed_s


def _certainty_equivalence(X, U, X_next, model, acceptance=None, config=None,
                           incumbent=None, seed=0):
    """
    Return ``(K or None, record, elapsed)`` of the naive baseline on the transitions.

    With ``acceptance`` the gain is applied only as the step the acceptance test takes
    (:func:`dc_designer.core.redesign.accepted_step`, as for a design), on ``model``, or
    with ``config.vertices == 'learned'`` on the model learned from the same transitions;
    its ``basis`` is then ``'validation'`` when the test's validation bounds the
    divergence probability by ``config.max_divergence``.
    """
    started = time.perf_counter()
    known = np.all(np.isfinite(X_next), axis=1)
    try:
        K, _, _ = certainty_equivalence_gain(X[known], U[known], X_next[known], model.Q,
                                             model.R)
        reason = None if np.all(np.isfinite(K)) else 'a non-finite gain'
    except ValueError as error:
        K, reason = None, str(error)
    has_gain = reason is None
    record = {'status': 'optimal' if has_gain else 'bad_input', 'has_gain': has_gain,
              'reason': reason, 'certified_scope': 'none', 'discarded': 0,
              'n_samples': int(len(X)), 'applied': has_gain, 'basis': 'none',
              'baseline': 'certainty_equivalence'}
    if not has_gain or acceptance is None:
        return (K if has_gain else None), record, time.perf_counter() - started
    K, record = _accepted_baseline_gain(np.asarray(K, dtype=float), record, X, U, X_next,
                                        model, acceptance, config, incumbent, seed)
    return K, record, time.perf_counter() - started


def _accepted_baseline_gain(K, record, X, U, X_next, model, acceptance, config, incumbent,
                            seed):
    """Return ``(K or None, record)``: the baseline's gain through the acceptance test."""
    if config.vertices == 'learned':
        model, failure = learned_model_of_data(X, U, X_next, config, time.perf_counter())
        if failure is not None:
            return None, dict(record, applied=False, accept={'accepted': False,
                                                             'reason': failure.reason},
                              reason='no model to test on: %s' % failure.reason)
    outcome = RedesignOutcome(design=None, model=model,
                              **accepted_step(X, U, model, K, incumbent, acceptance, seed))
    record = dict(record, applied=outcome.K is not None, accept=outcome.acceptance_record())
    if outcome.K is None:
        record['reason'] = 'refused by the acceptance test: %s' % outcome.refusal
        return None, record
    validation = outcome.acceptance.validation
    if validation is not None and validation.passes(config.max_divergence):
        record['basis'] = 'validation'
    return outcome.K, record


def run_seed(settings, index):
    """
    Run seed ``index``'s closed loop with its redesigns, reporting finished blocks.

    The gain in force is fitted, as in the designer node, to the pairs recorded since the
    last applied gain (``pairs_under_gain``; all the pairs before the first).

    Returns
    -------
    SeedOutcome

    """
    model = settings.model()
    config = settings.design_config()
    acceptance = settings.acceptance()
    check_offset_mode(settings.offset)
    rng = seed_rng(settings.seed, index)
    n_blocks = settings.redesigns + 1
    K = np.array(settings.k0, dtype=float).reshape(model.n_u, model.n_x)
    linear = np.zeros(model.n_u)
    u_bar = linear
    x = np.zeros(model.n_x)
    X_parts, U_parts, next_parts = [], [], []
    costs, gains, offsets, designs, times = [], [], [], [], []
    diverged_block, applied_at = None, None
    for block in range(n_blocks):
        gains.append(K.tolist())
        offsets.append(u_bar.tolist())
        run = simulate_closed_loop(model, K, settings.steps, rng, x0=x, trials=1,
                                   bound=DIVERGENCE_BOUND, offset=u_bar)
        costs.append(float(run.cost[0]))
        if not run.stable[0]:
            diverged_block = block
            remaining = n_blocks - block - 1
            costs.extend([float('inf')] * remaining)
            gains.extend([None] * remaining)
            offsets.extend([None] * remaining)
            report_progress(remaining + 1)
            break
        x = run.X[0, -1]
        X_parts.append(run.X[0, :-1])
        U_parts.append(run.U[0])
        next_parts.append(run.X[0, 1:])
        if block < settings.redesigns:
            recorded = (block + 1) * settings.steps
            X_all, U_all = np.concatenate(X_parts), np.concatenate(U_parts)
            next_all = np.concatenate(next_parts)
            if settings.window:
                X_all, U_all = X_all[-settings.window:], U_all[-settings.window:]
                next_all = next_all[-settings.window:]
            seed = redesign_seed(settings.seed, index, block)
            if settings.baseline != 'none':
                if settings.baseline == 'ce_once' and block > 0:
                    K_new, record, elapsed = None, {
                        'status': SKIPPED, 'has_gain': False, 'applied': False,
                        'reason': 'ce_once: the first gain stays', 'basis': 'none',
                        'certified_scope': 'none', 'discarded': 0,
                        'n_samples': int(len(X_all))}, 0.0
                else:
                    K_new, record, elapsed = _certainty_equivalence(
                        X_all, U_all, next_all, model, acceptance, config,
                        FittedGain(None if applied_at is None else recorded - applied_at),
                        seed)
                designs.append(record)
                times.append(elapsed)
                if K_new is not None:
                    K, u_bar, applied_at = K_new, linear, recorded
                report_progress(1)
                continue
            reply, record, elapsed = _redesign(
                settings, model, config, acceptance, X_all, U_all, next_all,
                None if applied_at is None else recorded - applied_at, seed)
            designs.append(record)
            times.append(elapsed)
            if reply is not None and reply.K is not None:
                # The gain and its offset switch together (a linear gain: u_bar = 0).
                K, applied_at = reply.K, recorded
                u_bar = linear if reply.u_bar is None else reply.u_bar
        report_progress(1)
    return SeedOutcome(index=int(index), cost_path=costs, K_path=gains, u_bar_path=offsets,
                       diverged_block=diverged_block, designs=designs, design_times_s=times)


def run_seeds(settings, workers=1, progress=None, scheduler=None):
    """
    Run every seed, in this process or in ``workers`` spawned processes.

    Returns
    -------
    list of SeedOutcome
        In seed order; identical for any ``workers``.

    """
    return run_tasks(run_seed, [(settings, index) for index in range(settings.seeds)],
                     workers, progress, scheduler=scheduler,
                     units=[settings.redesigns + 1] * settings.seeds)


def _finite_or_none(value):
    """Return ``value`` as a float, or ``None`` when it is not finite."""
    value = float(value)
    return value if np.isfinite(value) else None


def _column_statistics(costs):
    """Return per-block median, 10 and 90 % points (inf counted) and survivors' median."""
    median, p10, p90, survivors = [], [], [], []
    for column in costs.T:
        # 'nearest' never interpolates between a finite cost and inf (which gives NaN).
        median.append(_finite_or_none(np.median(column)))
        p10.append(_finite_or_none(np.percentile(column, 10, method='nearest')))
        p90.append(_finite_or_none(np.percentile(column, 90, method='nearest')))
        finite = column[np.isfinite(column)]
        survivors.append(float(np.median(finite)) if finite.size else None)
    return median, p10, p90, survivors


def _time_statistics(times):
    """Return the total, median and largest of wall times in seconds (None if there are none)."""
    return {'total': float(np.sum(times)) if times else 0.0,
            'median': float(np.median(times)) if times else None,
            'max': float(np.max(times)) if times else None}


def summarise(settings, outcomes, yardstick, elapsed_s, workers=1):
    """
    Return the ``--json`` object of a run.

    Parameters
    ----------
    settings : IterateSettings
        The run's options.
    outcomes : list of SeedOutcome
        In seed order.
    yardstick : dict or None
        ``{'K': ..., 'cost': ..., 'source': ...}``.
    elapsed_s : float
        Wall time of the run.
    workers : int
        Processes used (reported; the numbers do not depend on it).

    """
    costs = np.array([outcome.cost_path for outcome in outcomes], dtype=float)
    median, p10, p90, survivors = _column_statistics(costs)
    diverged = [outcome.index for outcome in outcomes if outcome.diverged_block is not None]
    by_redesign = [0] * settings.redesigns
    attempted = [0] * settings.redesigns
    by_acceptance = 0
    status_counts, basis_counts = {}, {}
    for outcome in outcomes:
        for redesign, record in enumerate(outcome.designs):
            attempted[redesign] += 1
            if record['applied']:
                # 'none': applied with no basis (the baseline; never a refusal).
                basis = record.get('basis', 'none')
                basis_counts[basis] = basis_counts.get(basis, 0) + 1
            else:
                by_redesign[redesign] += 1
            if record['has_gain'] and not record['applied']:
                by_acceptance += 1
            status_counts[record['status']] = status_counts.get(record['status'], 0) + 1
    times = [t for outcome in outcomes for t in outcome.design_times_s]
    # The acceptance test's share of each redesign's wall time (design_time_s holds both).
    accept_times = [record['accept']['elapsed_s'] for outcome in outcomes
                    for record in outcome.designs if record.get('accept')]
    final_median = median[-1] if median else None
    summary = {
        'seeds': settings.seeds,
        'redesigns': settings.redesigns,
        'steps': settings.steps,
        'divergences': len(diverged),
        'diverged_seeds': diverged,
        'divergence_blocks': {str(outcome.index): outcome.diverged_block
                              for outcome in outcomes if outcome.diverged_block is not None},
        'applied_by_basis': dict(sorted(basis_counts.items())),
        'refusals': {'total': int(sum(by_redesign)), 'by_redesign': by_redesign,
                     'by_acceptance_test': by_acceptance,
                     'designs_by_redesign': attempted,
                     'status_counts': dict(sorted(status_counts.items()))},
        'diverged_handling': DIVERGED_HANDLING,
        'running_by_redesign': [int(n) for n in np.sum(np.isfinite(costs), axis=0)],
        'cost_median_by_redesign': median,
        'cost_p10_by_redesign': p10,
        'cost_p90_by_redesign': p90,
        'cost_median_survivors_by_redesign': survivors,
        'final_cost_median': final_median,
        'final_cost_median_survivors': survivors[-1] if survivors else None,
        'final_K': [_last_in_force(outcome.K_path) for outcome in outcomes],
        'K_path': [outcome.K_path for outcome in outcomes],
        'u_bar_path': [outcome.u_bar_path for outcome in outcomes],
        'cost_path': [[_finite_or_none(c) for c in outcome.cost_path] for outcome in outcomes],
        'designs': [outcome.designs for outcome in outcomes],
        'yardstick': yardstick,
        'target': _target(len(diverged), final_median, yardstick),
        'settings': dict(asdict(settings), workers=workers),
        'design_time_s': _time_statistics(times),
        'acceptance_time_s': _time_statistics(accept_times),
        'elapsed_s': float(elapsed_s),
    }
    return summary


def evaluate_final_gains(settings, outcomes, trials, steps=500, seed=2024, yardstick_K=None):
    """
    Evaluate each seed's final policy in the yardstick's protocol (docs/numerics.md).

    ``trials`` closed loops of ``steps`` steps from ``x0 = 0`` with the model's noise, the
    same draws for every gain (``default_rng(seed)``), so the figures compare the gains, not
    the noise: the block costs of a running loop are noisy (a block is 500 steps of one
    trajectory), this is not.

    Returns
    -------
    dict
        ``trials``, ``steps``, ``seed``; ``per_seed``: ``stable_pct`` and ``median_cost``
        (over the stable trials) of each final gain with its ``u_bar``;
        ``median_cost_over_seeds``, ``min_stable_pct``; and ``yardstick`` (the same for
        ``yardstick_K``) if given.

    """
    model = settings.model()

    def evaluate(K, u_bar=None):
        run = simulate_closed_loop(model, np.asarray(K, dtype=float), steps,
                                   np.random.default_rng(seed), trials=trials,
                                   bound=DIVERGENCE_BOUND, offset=u_bar)
        stable = run.cost[run.stable]
        return {'stable_pct': float(100.0 * np.mean(run.stable)),
                'median_cost': float(np.median(stable)) if stable.size else None}

    per_seed = [evaluate(_last_in_force(outcome.K_path), _last_in_force(outcome.u_bar_path))
                for outcome in outcomes]
    costs = [entry['median_cost'] for entry in per_seed if entry['median_cost'] is not None]
    out = {'trials': int(trials), 'steps': int(steps), 'seed': int(seed), 'per_seed': per_seed,
           'median_cost_over_seeds': float(np.median(costs)) if costs else None,
           'min_stable_pct': min(entry['stable_pct'] for entry in per_seed)}
    if yardstick_K is not None:
        out['yardstick'] = evaluate(np.reshape(yardstick_K, (model.n_u, model.n_x)))
    return out


def _last_in_force(path):
    """Return the last entry in force on a ``K_path`` or ``u_bar_path`` (a diverged seed's)."""
    return [gain for gain in path if gain is not None][-1]


def _target(divergences, final_median, yardstick):
    """Return the redesign target: no divergence, final median within 10 % of the yardstick."""
    if not yardstick or yardstick.get('cost') is None:
        return None
    limit = (1.0 + TARGET_TOLERANCE) * yardstick['cost']
    within = final_median is not None and final_median <= limit
    return {'zero_divergences': divergences == 0, 'final_cost_limit': limit,
            'final_within_tolerance': bool(within), 'met': bool(within and divergences == 0)}


def build_parser():
    """Return the command-line parser."""
    parser = argparse.ArgumentParser(
        prog='iterate',
        description='Iterative redesign offline on the true plant: blocks of closed loop, '
                    'a redesign from the recorded data after each, over several seeds.')
    parser.add_argument('--seeds', type=integer(1), default=20)
    parser.add_argument('--redesigns', type=integer(0), default=20)
    parser.add_argument('--steps', type=integer(1), default=500,
                        help='steps per block (default 500)')
    parser.add_argument('--k0', type=number_list, default=[0.0, 0.0],
                        help='initial gain, row-major, comma-separated (default 0,0)')
    parser.add_argument('--gamma', type=number(0.0), default=10.0)
    parser.add_argument('--relax', choices=relaxation_names(), default='trim')
    parser.add_argument('--formulation', choices=FORMULATIONS, default='dc')
    parser.add_argument('--variant', choices=VARIANTS, default='paper')
    parser.add_argument('--backend', choices=backend_names(), default='clarabel')
    parser.add_argument('--window', type=integer(0), default=0,
                        help='newest recorded pairs each redesign sees (0 = all)')
    add_model_arguments(parser)
    parser.add_argument('--vertices', choices=VERTICES, default='jacobians',
                        help="the design's candidate models: the model's Jacobians, or a "
                        "model learned at each redesign from the loop's transitions (the "
                        '--model then only simulates the plant)')
    parser.add_argument('--baseline', choices=BASELINES, default='none',
                        help="'ce': the naive baseline instead of the design, re-fitted at "
                        'every redesign (certainty equivalence: one linear least-squares '
                        'model and its Riccati gain, applied with no publish rule; with '
                        '--accept simulate only through the acceptance test, as a design); '
                        "'ce_once': fitted at the first redesign only")
    parser.add_argument('--seed', type=integer(0), default=0,
                        help='base seed; seed i draws from SeedSequence([seed, i])')
    parser.add_argument('--workers', type=integer(1), default=1,
                        help='processes (spawn); the numbers do not depend on it')
    parser.add_argument('--scheduler', default=None,
                        help='a Dask scheduler, tcp://HOST:PORT (default $%s): run the seeds '
                        'on its workers instead; the numbers do not change' % SCHEDULER_ENV)
    parser.add_argument('--accept', choices=ACCEPT_MODES, default='none',
                        help="'simulate': apply a design (or the --baseline gain) only "
                        "through the designer node's acceptance test on the model (default "
                        'none)')
    parser.add_argument('--accept-rollouts', type=integer(1), default=AcceptanceConfig.rollouts,
                        help='rollouts per candidate and of the validation (default '
                        '%(default)s)')
    parser.add_argument('--accept-horizon', type=integer(1), default=AcceptanceConfig.horizon,
                        help='steps per rollout (default %(default)s)')
    parser.add_argument('--max-divergence', type=float, default=DesignConfig.max_divergence,
                        help='a validation is a basis when its 95 %% bound on the divergence '
                        'probability is at most this (default %(default)s)')
    parser.add_argument('--publish-unproven', action='store_true',
                        help='apply a returned gain with no certificate and no passing '
                        'validation too (the node: publish_unproven)')
    parser.add_argument('--offset', choices=OFFSET_MODES, default='zero',
                        help="'two_stage': apply stage two's u_bar with each applied gain "
                        'when its guard keeps one, as the node does (default zero)')
    parser.add_argument('--evaluate-trials', type=integer(0), default=1000,
                        help='evaluate each final gain (and the yardstick gain) over this '
                        'many trials of the yardstick protocol, common noise (default 1000; '
                        '0 = off)')
    parser.add_argument('--json', metavar='FILE', help='write the results as JSON')
    parser.add_argument('--plot', metavar='FILE.png', help='write the cost and gain paths')
    parser.add_argument('--yardstick-k', type=number_list,
                        help='yardstick gain (default for paper_example: %s)'
                        % ','.join(str(k) for k in YARDSTICK_K))
    parser.add_argument('--yardstick-cost', type=number(0.0),
                        help='yardstick cost (default for paper_example: %g)'
                        % YARDSTICK_COST)
    parser.add_argument('--no-progress', '--quiet', dest='no_progress', action='store_true',
                        help='no progress: neither the bar on a terminal nor, when stderr '
                        'is not a terminal, its line per finished block')
    return parser


def settings_from_args(args, parser):
    """Return the :class:`IterateSettings` of parsed ``args`` (``parser.error`` if bad)."""
    try:
        model, params = model_from_arguments(args)
    except ValueError as error:
        parser.error(str(error))
    if len(args.k0) != model.n_u * model.n_x:
        parser.error('--k0: expected %d values (n_u=%d rows of n_x=%d) but found %d'
                     % (model.n_u * model.n_x, model.n_u, model.n_x, len(args.k0)))
    settings = IterateSettings(
        model_name=args.model, model_params=params,
        k0=np.reshape(args.k0, (model.n_u, model.n_x)).tolist(), seeds=args.seeds,
        redesigns=args.redesigns, steps=args.steps, gamma=args.gamma,
        formulation=args.formulation, relax=args.relax, variant=args.variant,
        backend=args.backend, window=args.window, seed=args.seed, accept=args.accept,
        accept_rollouts=args.accept_rollouts, accept_horizon=args.accept_horizon,
        max_divergence=args.max_divergence, publish_unproven=args.publish_unproven,
        vertices=args.vertices, baseline=args.baseline, offset=args.offset)
    try:
        settings.design_config()
        settings.acceptance()
    except ValueError as error:
        parser.error(str(error))
    return settings


def resolve_yardstick(args, model_name):
    """Return the yardstick entry: the options, else the quoted values for paper_example."""
    quoted = model_name == 'paper_example'
    K = args.yardstick_k if args.yardstick_k is not None else (
        list(YARDSTICK_K) if quoted else None)
    cost = args.yardstick_cost if args.yardstick_cost is not None else (
        YARDSTICK_COST if quoted else None)
    if K is None and cost is None:
        return None
    given = args.yardstick_k is not None or args.yardstick_cost is not None
    source = ('command line (quoted values fill what is not given)' if given else
              'docs/numerics.md (the yardstick) via tools/yardstick.py (1000 trials x 500 '
              'steps, seed 0); '
              'quoted, not recomputed')
    return {'K': K, 'cost': cost, 'source': source}


def main(argv=None):
    """Parse the options, run the seeds, write the JSON and plot, print a summary."""
    parser = build_parser()
    args = parser.parse_args(join_negative_lists(sys.argv[1:] if argv is None else argv,
                                                 LIST_OPTIONS))
    settings = settings_from_args(args, parser)
    yardstick = resolve_yardstick(args, settings.model_name)
    # Redesigns slow down as the data grow (window 0), so the estimate runs low.
    progress = Progress(settings.seeds * (settings.redesigns + 1), unit='blocks',
                        enabled=not args.no_progress, width=24, lines='iterate')
    started = time.perf_counter()
    try:
        outcomes = run_seeds(settings, args.workers, progress,
                             scheduler_address(args.scheduler))
    except SchedulerError as error:
        print('iterate: %s' % error, file=sys.stderr)
        return 1
    except KeyboardInterrupt:
        print('interrupted', file=sys.stderr)
        return 130
    except Exception as error:  # noqa: B902 - a worker's failure ends the run with status 1
        print('failed: %s: %s' % (type(error).__name__, error), file=sys.stderr)
        return 1
    summary = summarise(settings, outcomes, yardstick, time.perf_counter() - started,
                        workers=args.workers)
    if args.evaluate_trials:
        summary['final_gain_evaluation'] = evaluate_final_gains(
            settings, outcomes, args.evaluate_trials,
            yardstick_K=(yardstick or {}).get('K'))
    if args.json:
        save_json(args.json, summary)
        print('wrote %s' % args.json, file=sys.stderr)
    if args.plot:
        plot_iterate(summary, args.plot)
        print('wrote %s' % args.plot, file=sys.stderr)
    print(format_summary(summary))
    return 0


def format_summary(summary):
    """Return a short text table of the cost path, divergences and refusals."""
    def cell(value):
        return 'inf' if value is None else '%.3f' % value

    last = summary['redesigns']
    marks = sorted({b for b in (0, 5, 10, 20, last) if b <= last})
    lines = ['block   median(inf counted)  median(survivors)  refusals(after block)']
    for b in marks:
        # refusals of the redesign after block b (none after the last block)
        refused = summary['refusals']['by_redesign'][b] if b < last else '-'
        lines.append('%5d   %19s  %17s  %s'
                     % (b, cell(summary['cost_median_by_redesign'][b]),
                        cell(summary['cost_median_survivors_by_redesign'][b]), refused))
    lines.append('divergences %d of %d seeds %s; refusals %d of %d designs (%d with a gain, '
                 'refused by the acceptance test or the publish rule); %.0f s'
                 % (summary['divergences'], summary['seeds'], summary['diverged_seeds'],
                    summary['refusals']['total'],
                    sum(summary['refusals']['designs_by_redesign']),
                    summary['refusals']['by_acceptance_test'], summary['elapsed_s']))
    applied = summary['applied_by_basis']
    lines.append('redesigns applied, by the basis they were applied on: %s; refused %d'
                 % (', '.join('%s %d' % item for item in applied.items()) or 'none applied',
                    summary['refusals']['total']))
    evaluation = summary.get('final_gain_evaluation')
    if evaluation:
        line = ('final gains in the yardstick protocol (%d trials from x0 = 0, common '
                'noise): the least stable one stable in %.1f %% of trials, median cost over '
                'seeds %s'
                % (evaluation['trials'], evaluation['min_stable_pct'],
                   cell(evaluation['median_cost_over_seeds'])))
        if evaluation.get('yardstick'):
            line += ' (yardstick gain: %s)' % cell(evaluation['yardstick']['median_cost'])
        lines.append(line)
    if summary['target'] is not None:
        lines.append('target (no divergence, final median <= %.3f): %s'
                     % (summary['target']['final_cost_limit'],
                        'met' if summary['target']['met'] else 'not met'))
    return '\n'.join(lines)


if __name__ == '__main__':
    sys.exit(main())
