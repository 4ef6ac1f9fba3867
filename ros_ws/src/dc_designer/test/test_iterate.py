"""Tests of the offline iterative redesign loop (``iterate``)."""

from dataclasses import replace
import json

from dc_designer.core.redesign import MIN_FIT_PAIRS, SWITCH_MARGIN_PAIRS
from dc_designer.experiments.arguments import join_negative_lists
from dc_designer.experiments.iterate import (format_summary, IterateSettings, LIST_OPTIONS,
                                             main, run_seed, run_seeds, summarise)
import numpy as np
import pytest

# A linear plant (unstable open loop, eigenvalue 1.02) on which strict designs exist: its
# Jacobians are constant, so the hull is one point and the robust/DC SDPs are feasible.
LINEAR = {'A': [[1.02, 0.1], [0.0, 0.95]], 'B': [[0.0], [0.5]]}
LINEAR_K0 = [[-0.2, -0.5]]  # stabilising: spectral radius of A + B K0 is about 0.92

# Outputs that are wall times (or the worker count) and may differ between equal runs.
TIMING_KEYS = ('elapsed_s', 'design_time_s', 'acceptance_time_s')


def linear_settings(**overrides):
    """Return short settings on the linear plant with strict designs."""
    fields = {'model_name': 'linear', 'model_params': LINEAR, 'k0': LINEAR_K0, 'seeds': 3,
              'redesigns': 5, 'steps': 200, 'relax': 'none', 'gamma': 10.0}
    fields.update(overrides)
    return IterateSettings(**fields)


def gain_steps(outcomes):
    """Return ``|K_{b+1} - K_b|`` (Frobenius), one row per seed, one column per redesign."""
    rows = []
    for outcome in outcomes:
        path = np.array(outcome.K_path, dtype=float).reshape(len(outcome.K_path), -1)
        rows.append(np.linalg.norm(np.diff(path, axis=0), axis=1))
    return np.array(rows)


def comparable(summary):
    """Return ``summary`` without the wall times and the worker count."""
    out = {key: value for key, value in summary.items() if key not in TIMING_KEYS}
    out['settings'] = {key: value for key, value in summary['settings'].items()
                       if key != 'workers'}
    return out


def test_large_gamma_keeps_the_gain_close_to_the_data():
    loose = run_seeds(linear_settings(gamma=0.0, redesigns=3))
    tight = run_seeds(linear_settings(gamma=1e3, redesigns=3))
    for outcomes in (loose, tight):
        assert all(record['has_gain'] for o in outcomes for record in o.designs)
        assert all(o.diverged_block is None for o in outcomes)
    steps_loose, steps_tight = gain_steps(loose), gain_steps(tight)
    # gamma = 0 is robust LQR on a single vertex: one jump to the same gain whatever the
    # data, then no move. Large gamma keeps Gamma_des near the data's: smaller steps.
    assert np.mean(steps_loose[:, 0]) > 0.5
    assert np.all(steps_loose[:, 1:] < 1e-4)
    assert np.mean(steps_tight[:, 0]) < 0.35 * np.mean(steps_loose[:, 0])
    assert np.mean(steps_tight) < 0.5 * np.mean(steps_loose)
    assert np.all(steps_tight[:, 0] > 1e-3)  # the gain does move: a design was applied


def test_refused_designs_keep_the_gain_in_force():
    # The paper's example with strict designs: the sampled input gains change sign, so every
    # design is infeasible and the initial gain must stay in force.
    settings = IterateSettings(seeds=2, redesigns=3, steps=200, relax='none', k0=[[0.0, 0.0]])
    outcomes = run_seeds(settings)
    summary = summarise(settings, outcomes, None, 0.0)
    assert summary['refusals']['total'] == settings.seeds * settings.redesigns
    assert summary['refusals']['by_redesign'] == [settings.seeds] * settings.redesigns
    # A refusal is not a redesign applied on no basis.
    assert summary['applied_by_basis'] == {}
    assert 'none applied; refused %d' % summary['refusals']['total'] in format_summary(
        dict(summary, elapsed_s=0.0))
    assert summary['divergences'] == 0
    for path in summary['K_path']:
        assert path == [[[0.0, 0.0]]] * (settings.redesigns + 1)
    for designs in summary['designs']:
        assert all(not record['has_gain'] and record['reason'] for record in designs)


def test_state_continues_across_blocks():
    # With no redesign the blocks are one long simulation: the recorded cost of block 1 is
    # not that of a fresh start, and a seed reproduces exactly.
    settings = linear_settings(redesigns=1, seeds=1, steps=50)
    first = run_seed(settings, 0)
    again = run_seed(settings, 0)
    assert first.cost_path == again.cost_path and first.K_path == again.K_path
    assert run_seed(settings, 1).cost_path != first.cost_path


def test_divergence_stops_the_seed_and_is_counted():
    # K0 = 0 on a plant with an eigenvalue 1.2: the state leaves the bound within 60 steps.
    settings = linear_settings(model_params={'A': [[1.2, 0.0], [0.0, 0.5]], 'B': [[0.0], [1.0]]},
                               k0=[[0.0, 0.0]], redesigns=2, steps=200)
    outcomes = run_seeds(settings)
    summary = summarise(settings, outcomes, None, 0.0)
    assert summary['divergences'] == settings.seeds
    assert summary['diverged_seeds'] == list(range(settings.seeds))
    assert summary['cost_median_by_redesign'] == [None] * 3
    assert summary['cost_median_survivors_by_redesign'] == [None] * 3
    for outcome in outcomes:
        assert outcome.diverged_block == 0 and outcome.designs == []
        assert outcome.K_path[1:] == [None, None]
        assert all(np.isinf(outcome.cost_path))
    assert summary['refusals']['designs_by_redesign'] == [0, 0]
    assert summary['running_by_redesign'] == [0, 0, 0]


def test_json_invariants_and_reproducibility(tmp_path):
    argv = ['--model', 'linear', '--A', '1.02,0.1,0,0.95', '--B', '0,0.5', '--relax', 'none',
            '--k0', '-0.2,-0.5', '--seeds', '3', '--redesigns', '4', '--steps', '150',
            '--evaluate-trials', '200', '--no-progress']
    outputs = []
    for run, workers in enumerate((1, 1, 2)):
        path = tmp_path / ('run%d.json' % run)
        plot = tmp_path / ('run%d.png' % run)
        assert main(argv + ['--workers', str(workers), '--json', str(path),
                            '--plot', str(plot)]) == 0
        assert plot.stat().st_size > 1000
        outputs.append(json.loads(path.read_text()))
    summary = outputs[0]
    assert comparable(outputs[0]) == comparable(outputs[1])  # same numbers twice
    assert comparable(outputs[0]) == comparable(outputs[2])  # workers 1 vs 2
    blocks = summary['redesigns'] + 1
    assert (summary['seeds'], summary['redesigns'], summary['steps']) == (3, 4, 150)
    for key in ('cost_median_by_redesign', 'cost_median_survivors_by_redesign',
                'cost_p10_by_redesign', 'cost_p90_by_redesign'):
        assert len(summary[key]) == blocks
    assert len(summary['K_path']) == len(summary['final_K']) == summary['seeds']
    assert all(len(path) == blocks for path in summary['K_path'])
    assert all(len(costs) == blocks for costs in summary['cost_path'])
    assert 0 <= summary['divergences'] <= summary['seeds']
    assert len(summary['running_by_redesign']) == blocks
    assert summary['running_by_redesign'][-1] == summary['seeds'] - summary['divergences']
    assert summary['divergences'] == len(summary['diverged_seeds'])
    assert len(summary['refusals']['by_redesign']) == summary['redesigns']
    assert summary['refusals']['total'] == sum(summary['refusals']['by_redesign'])
    assert summary['final_cost_median'] == summary['cost_median_by_redesign'][-1]
    assert [path[-1] for path in summary['K_path']] == summary['final_K']
    assert all(path[0] == [[-0.2, -0.5]] for path in summary['K_path'])
    assert summary['yardstick'] is None  # no quoted yardstick for the linear model
    assert summary['settings']['window'] == 0 and summary['settings']['relax'] == 'none'
    assert 'inf' in summary['diverged_handling']
    costs = np.array(summary['cost_path'], dtype=float)
    assert np.allclose(np.median(costs, axis=0), summary['cost_median_by_redesign'])
    # The final gains in the yardstick protocol: on this linear plant every final gain is
    # stabilising (checked by its eigenvalues), so every trial stays bounded.
    evaluation = summary['final_gain_evaluation']
    assert (evaluation['trials'], evaluation['steps']) == (200, 500)
    assert len(evaluation['per_seed']) == summary['seeds']
    A, B = np.array([[1.02, 0.1], [0.0, 0.95]]), np.array([[0.0], [0.5]])
    for K, entry in zip(summary['final_K'], evaluation['per_seed']):
        assert max(abs(np.linalg.eigvals(A + B @ np.array(K)))) < 1.0
        assert entry['stable_pct'] == 100.0 and entry['median_cost'] > 0.0
    assert evaluation['min_stable_pct'] == 100.0
    assert evaluation['median_cost_over_seeds'] == pytest.approx(
        np.median([entry['median_cost'] for entry in evaluation['per_seed']]))


def test_window_limits_the_data_of_each_redesign():
    settings = linear_settings(seeds=1, redesigns=3, steps=100, window=150)
    outcome = run_seed(settings, 0)
    assert [record['n_samples'] for record in outcome.designs] == [100, 150, 150]
    unlimited = run_seed(linear_settings(seeds=1, redesigns=3, steps=100), 0)
    assert [record['n_samples'] for record in unlimited.designs] == [100, 200, 300]


def test_yardstick_defaults_for_the_paper_example(tmp_path):
    path = tmp_path / 'out.json'
    assert main(['--seeds', '1', '--redesigns', '0', '--steps', '20', '--k0', '-0.1,-1.0',
                 '--no-progress', '--json', str(path)]) == 0
    summary = json.loads(path.read_text())
    assert summary['yardstick']['K'] == [-0.1026, -1.7815]
    assert summary['yardstick']['cost'] == pytest.approx(7.165)
    assert summary['refusals'] == {'total': 0, 'by_redesign': [], 'designs_by_redesign': [],
                                   'by_acceptance_test': 0, 'status_counts': {}}
    assert main(['--seeds', '1', '--redesigns', '0', '--steps', '20', '--no-progress',
                 '--yardstick-cost', '5', '--json', str(path)]) == 0
    assert json.loads(path.read_text())['yardstick']['cost'] == 5.0


def test_negative_lists_and_bad_options(capsys):
    assert join_negative_lists(['--k0', '-0.1,-1.0', '--seeds', '2'], LIST_OPTIONS) == \
        ['--k0=-0.1,-1.0', '--seeds', '2']
    for argv, word in ((['--k0', '1,2,3'], '--k0'), (['--gamma', '-1'], '--gamma'),
                       (['--model', 'linear'], '--A'), (['--A', '1'], '--A'),
                       (['--k0', 'a,b'], '--k0')):
        with pytest.raises(SystemExit) as exit_info:
            main(argv + ['--no-progress'])
        assert exit_info.value.code == 2
        assert word in capsys.readouterr().err


def test_acceptance_test_gates_every_applied_gain():
    # On the linear plant the strict DC designs exist; with --accept simulate each one is
    # applied only as the step the acceptance test took, and a refused one keeps the gain.
    # As in the designer node, the gain in force the test starts from is the least-squares
    # fit to the pairs recorded under it, not the gain iterate applied itself.
    settings = linear_settings(accept='simulate', accept_rollouts=16, accept_horizon=200,
                               seeds=2, redesigns=4)
    outcomes = run_seeds(settings)
    summary = summarise(settings, outcomes, None, 0.0)
    by_acceptance = 0
    for outcome in outcomes:
        for block, record in enumerate(outcome.designs):
            K_before = np.array(outcome.K_path[block])
            K_after = np.array(outcome.K_path[block + 1])
            assert record['has_gain'], record
            accept = record['accept']
            assert record['applied'] == accept['accepted']
            K_fitted = np.array(accept['K_incumbent'])
            # The exploration noise (std 0.22) dominates u on this plant's small states, so
            # the fit of 500 pairs is off by up to ~0.1 (test_redesign checks its error).
            np.testing.assert_allclose(K_fitted, K_before, atol=0.2)
            assert not np.array_equal(K_fitted, K_before), 'fitted, not copied'
            # The fit takes the pairs recorded since the last applied gain, less the switch
            # margin (all of them before the first), at most the newest 500.
            recorded = (block + 1) * settings.steps
            applied = [b for b in range(block) if outcome.designs[b]['applied']]
            available = recorded if not applied else \
                (recorded - (applied[-1] + 1) * settings.steps) - SWITCH_MARGIN_PAIRS
            assert accept['fitted_pairs'] == min(available, 500) >= MIN_FIT_PAIRS
            if accept['accepted']:
                step = K_fitted + accept['alpha'] * (np.array(accept['K_design']) - K_fitted)
                np.testing.assert_allclose(K_after, step)
                passed = accept['candidates'][-1]
                assert passed['diverged'] == 0 and 2 * passed['wins'] > 16
                assert passed['median_cost'] < accept['incumbent_median_cost']
            else:
                by_acceptance += 1
                np.testing.assert_array_equal(K_after, K_before)
    assert summary['refusals']['by_acceptance_test'] == by_acceptance
    assert summary['refusals']['total'] == by_acceptance
    # Applied and refused designs are counted apart: the bases count the applied ones only.
    applied = sum(record['applied'] for outcome in outcomes for record in outcome.designs)
    assert sum(summary['applied_by_basis'].values()) == applied
    assert 'none' not in summary['applied_by_basis']
    assert applied + by_acceptance == settings.seeds * settings.redesigns
    # The first design improves on the poor K0 by far: it is taken.
    assert all(outcome.designs[0]['applied'] for outcome in outcomes)
    # Reproducible: the acceptance rollouts are seeded from the seed, not the clock.
    again = run_seed(settings, 0)
    assert again.K_path == outcomes[0].K_path and again.cost_path == outcomes[0].cost_path


def test_bad_accept_option_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['--accept', 'maybe', '--seeds', '1', '--redesigns', '0'])
    assert exit_info.value.code == 2
    assert "--accept: invalid choice: 'maybe'" in capsys.readouterr().err


def test_learned_vertices_redesign_from_the_loops_transitions(monkeypatch):
    """The plant is only simulated: each redesign fits its model to the recorded loop."""
    from dc_plant.model.models import PaperExample

    def no_jacobians(self, x, u):
        raise AssertionError('a learned redesign linearised the plant')

    monkeypatch.setattr(PaperExample, 'jacobians', no_jacobians)
    settings = IterateSettings(seeds=1, redesigns=2, steps=300, relax='soft',
                               vertices='learned', accept='simulate', accept_rollouts=20,
                               accept_horizon=200)
    outcome = run_seed(settings, 0)
    assert len(outcome.designs) == 2
    for index, record in enumerate(outcome.designs):
        assert record['status'] == 'optimal', record['reason']
        # Every recorded step but the newest block's last has its successor.
        assert record['learned_model']['n_transitions'] == 300 * (index + 1)
        # An accepted step is validated, on the learned model; a refused one is not.
        accept = record['accept']
        assert (accept['validation'] is not None) == accept['accepted'], accept
    validations = [record['accept']['validation'] for record in outcome.designs
                   if record['accept']['accepted']]
    assert validations, [record['accept'] for record in outcome.designs]
    assert all(validation['model'].startswith('learned model') for validation in validations)
    # The same loop on the Jacobians reaches the plant's (a crash is a refusal in iterate).
    record = run_seed(IterateSettings(seeds=1, redesigns=1, steps=300, relax='soft'),
                      0).designs[0]
    assert record['status'] == 'solver_error' and 'linearised the plant' in record['reason']


@pytest.mark.parametrize('baseline', ['ce', 'ce_once'])
def test_the_certainty_equivalence_loop_applies_the_riccati_gain_of_its_fit(baseline):
    from dc_designer.core.identification import certainty_equivalence_gain
    settings = IterateSettings(seeds=1, redesigns=2, steps=300, baseline=baseline,
                               model_name='linear',
                               model_params={'A': [[0.9, 0.2], [0.0, 0.8]],
                                             'B': [[0.0], [1.0]]})
    outcome = run_seed(settings, 0)
    first = outcome.designs[0]
    assert first['baseline'] == 'certainty_equivalence' and first['applied']
    assert outcome.K_path[1] != outcome.K_path[0]
    if baseline == 'ce_once':
        assert outcome.designs[1]['status'] == 'skipped'
        assert outcome.K_path[2] == outcome.K_path[1]
    else:
        assert outcome.designs[1]['applied'] and outcome.K_path[2] != outcome.K_path[1]
    # The first gain is the Riccati gain of the linear fit of the first block, which is
    # re-simulated here from the seed's generator.
    from dc_designer.experiments.iterate import DIVERGENCE_BOUND, seed_rng
    from dc_plant.model.simulation import simulate_closed_loop
    model = settings.model()
    run = simulate_closed_loop(model, np.zeros((1, 2)), 300, seed_rng(0, 0), x0=np.zeros(2),
                               trials=1, bound=DIVERGENCE_BOUND)
    K, _, _ = certainty_equivalence_gain(run.X[0, :-1], run.U[0], run.X[0, 1:], model.Q,
                                         model.R)
    np.testing.assert_allclose(outcome.K_path[1], K, rtol=1e-12)


def test_the_certainty_equivalence_gain_passes_the_acceptance_test_when_asked():
    """``--baseline ce --accept simulate``: the CE gain is applied only as the test's step."""
    settings = IterateSettings(seeds=1, redesigns=3, steps=300, baseline='ce',
                               accept='simulate', accept_rollouts=16, accept_horizon=200,
                               model_name='linear',
                               model_params={'A': [[0.9, 0.2], [0.0, 0.8]],
                                             'B': [[0.0], [1.0]]})
    outcome = run_seed(settings, 0)
    for block, record in enumerate(outcome.designs):
        assert record['baseline'] == 'certainty_equivalence' and record['has_gain']
        accept = record['accept']
        assert record['applied'] == accept['accepted'], record
        K_before = np.array(outcome.K_path[block])
        K_after = np.array(outcome.K_path[block + 1])
        if accept['accepted']:
            K_fitted = np.array(accept['K_incumbent'])
            step = K_fitted + accept['alpha'] * (np.array(accept['K_design']) - K_fitted)
            np.testing.assert_allclose(K_after, step)
            assert record['basis'] in ('validation', 'none')
        else:
            np.testing.assert_array_equal(K_after, K_before)
            assert record['reason'].startswith('refused by the acceptance test')
    assert outcome.designs[0]['applied']  # from K0 = 0 the Riccati gain of the fit wins
    summary = summarise(settings, [outcome], None, 0.0)
    refused = sum(not record['applied'] for record in outcome.designs)
    assert summary['refusals']['by_acceptance_test'] == summary['refusals']['total'] == refused
    # Without --accept the same baseline applies every gain as it is: no test record.
    plain = run_seed(replace(settings, accept='none'), 0)
    assert all(record['applied'] and 'accept' not in record for record in plain.designs)


def test_off_a_terminal_each_finished_block_prints_a_line(capsys):
    argv = ['--model', 'linear', '--A', '1.02,0.1,0,0.95', '--B', '0,0.5', '--relax', 'none',
            '--k0', '-0.2,-0.5', '--seeds', '2', '--redesigns', '2', '--steps', '100',
            '--evaluate-trials', '0']
    assert main(argv) == 0
    err = capsys.readouterr().err  # captured: not a terminal
    lines = [line for line in err.splitlines() if line.startswith('iterate: ')]
    assert [line.split(' (')[0] for line in lines] == \
        ['iterate: %d/6 blocks' % done for done in range(1, 7)]
    assert main(argv + ['--no-progress']) == 0
    assert 'iterate: ' not in capsys.readouterr().err
