"""The ``reproduce`` tool run as a user runs it (main(argv)), on a few trials."""

import json

import clarabel
from dc_designer.experiments import protocol as experiment
from dc_designer.experiments.protocol import CONTROLLERS, DEPARTURES
from dc_designer.experiments.reproduce import DEPARTURE_FLAGS, main
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest

PNG_SIGNATURE = b'\x89PNG\r\n\x1a\n'
# Fields that legitimately differ between otherwise identical runs.
VOLATILE = ('elapsed_s', 'workers')


def run(tmp_path, name, *argv):
    """Run ``reproduce`` with ``argv`` writing ``name``.json; return the parsed JSON."""
    path = tmp_path / (name + '.json')
    assert main(['--no-progress', '--json', str(path)] + [str(a) for a in argv]) == 0
    with open(path) as handle:
        return json.load(handle)


def numbers(report):
    """Return the report without the fields that vary from run to run."""
    return {key: value for key, value in report.items() if key not in VOLATILE}


def check_invariants(report, trials):
    """Assert the structural invariants of a report of ``trials`` trials."""
    assert report['trials'] == trials
    for name in CONTROLLERS:
        assert 0.0 <= report['stable_pct'][name] <= 100.0
        cost = report['median_cost'][name]
        assert cost is None or (np.isfinite(cost) and cost > 0)
        assert (cost is None) == (report['cost_trials'][name] == 0)
    for name in ('robust', 'dc'):
        assert 0.0 <= report['no_design_pct'][name] <= 100.0
        assert report['stable_pct'][name] + report['no_design_pct'][name] <= 100.0 + 1e-9
        assert sum(report['design_status'][name].values()) == trials
    assert set(report['departures']) == set(DEPARTURES)
    assert report['paper'] == {'lqr': 0.0, 'robust': 64.9, 'dc': 94.8}


@pytest.fixture(scope='module')
def strict_runs(tmp_path_factory):
    """Run strict twice, one and two workers, same seed; the first also writes Figure 1."""
    tmp_path = tmp_path_factory.mktemp('strict')
    plot = tmp_path / 'figure1.png'
    one = run(tmp_path, 'one', '--mode', 'strict', '--trials', 5, '--seed', 3,
              '--plot', plot)
    two = run(tmp_path, 'two', '--mode', 'strict', '--trials', 5, '--seed', 3,
              '--workers', 2)
    return one, two, plot


@pytest.fixture(scope='module')
def published_runs(tmp_path_factory):
    """Run the published mode: one worker with the figure, two workers, and every flag off once."""
    tmp_path = tmp_path_factory.mktemp('published')
    plot = tmp_path / 'figure1.png'
    one = run(tmp_path, 'one', '--mode', 'published', '--trials', 4, '--plot', plot)
    two = run(tmp_path, 'two', '--mode', 'published', '--trials', 4, '--workers', 2)
    toggled = {name: run(tmp_path, name, '--mode', 'published', '--trials', 1,
                         '--' + DEPARTURE_FLAGS[name])
               for name in DEPARTURES}
    return one, two, toggled, plot


def test_strict_report_structure_and_invariants(strict_runs):
    one, _, _ = strict_runs
    check_invariants(one, 5)
    assert one['mode'] == 'strict' and one['gamma'] == 10.0
    assert not any(one['departures'].values())
    for name in ('robust', 'dc'):
        # Strict: a trial is simulated exactly when its gain is certified.
        assert one['no_design_pct'][name] == pytest.approx(100.0 - one['certified_pct'][name])
        designed = sum(count for status, count in one['design_status'][name].items()
                       if status == 'optimal')
        assert one['no_design_pct'][name] == pytest.approx(100.0 * (5 - designed) / 5)


def test_strict_numbers_do_not_depend_on_workers_or_rerun(strict_runs, tmp_path):
    one, two, _ = strict_runs
    assert two['workers'] == 2 and one['workers'] == 1
    assert numbers(one) == numbers(two)
    again = run(tmp_path, 'again', '--mode', 'strict', '--trials', 5, '--seed', 3)
    assert numbers(again) == numbers(one)


def test_published_report_structure_and_invariants(published_runs):
    one, _, _, _ = published_runs
    check_invariants(one, 4)
    assert all(one['departures'].values())
    assert one['certified_pct'] == {'robust': 0.0, 'dc': 0.0}
    assert any('never certified' in note for note in one['notes'])
    # Every trial's DC gain is designed on the first trial's hull.
    assert one['dc_first_hull_vertices'] > 0
    assert one['solver_path'] == experiment.PUBLISHED_PATH
    for name in CONTROLLERS:
        distance = one['distance_to_paper'][name]
        assert distance['pp'] == pytest.approx(one['stable_pct'][name] - one['paper'][name])
        p, q = one['stable_pct'][name] / 100.0, one['paper'][name] / 100.0
        # The standard error of the difference of two proportions (4 trials here, 1000 there).
        assert distance['se_pp'] == pytest.approx(
            100.0 * np.sqrt(p * (1 - p) / 4 + q * (1 - q) / 1000))


def test_published_numbers_do_not_depend_on_workers(published_runs):
    one, two, _, _ = published_runs
    assert numbers(one) == numbers(two)


@pytest.mark.parametrize('name', DEPARTURES)
def test_each_departure_flag_switches_only_its_departure(published_runs, name):
    _, _, toggled, _ = published_runs
    report = toggled[name]
    check_invariants(report, 1)
    assert report['departures'] == {other: other != name for other in DEPARTURES}


def test_first_hull_flag_changes_the_dc_design(published_runs):
    _, _, toggled, _ = published_runs
    assert 'dc_first_hull_vertices' in toggled['read_iterate']
    assert 'dc_first_hull_vertices' not in toggled['first_hull_dc']


def test_first_hull_dc_designs_each_trial_with_its_own_moments():
    # The notebook's loop: the first sample's hull, each trial's X_grid, U_grid. Two trials'
    # DC gains on the same vertices differ, through their Gamma_data alone.
    model = make_model('paper_example')
    protocol = experiment.prepare_protocol('published', 0, (10.0,))
    A, B = protocol.first_hull
    X0, U0 = experiment.sample_grid(model, 0, 0)
    assert len(A) == len(experiment.hull_of_models(*model.jacobians(X0, U0)))
    gains = []
    for trial in (1, 2):
        X, U = experiment.sample_grid(model, 0, trial)
        design = experiment.design_gain(model, X, U, protocol, 'dc', 10.0, trial=trial,
                                        vertices=protocol.first_hull)
        assert design.designed
        gains.append(design.K)
    assert not np.allclose(gains[0], gains[1])


def test_the_published_solver_path_is_clarabels_defaults_and_switchable():
    options = experiment.published_solver_options(experiment.PUBLISHED_PATH)
    # Clarabel's own defaults, read from the installed solver (the authors ran them).
    defaults = clarabel.DefaultSettings()
    assert options == {name: getattr(defaults, name) for name in options}
    assert set(options) >= {'tol_gap_abs', 'tol_gap_rel', 'tol_feas', 'tol_infeas_abs',
                            'tol_infeas_rel', 'max_iter',
                            'equilibrate_enable', 'presolve_enable',
                            'chordal_decomposition_enable'}
    off = experiment.published_solver_options({'lmi': '3x3', 'chordal': False, 'tol': 1e-9})
    assert off['chordal_decomposition_enable'] is False and off['tol_feas'] == 1e-9
    assert off['tol_infeas_abs'] == off['tol_infeas_rel'] == 1e-9
    with pytest.raises(ValueError, match='path: expected lmi in'):
        experiment.check_path({'lmi': '4x4', 'chordal': True, 'tol': 1e-8})
    with pytest.raises(SystemExit):
        main(['--mode', 'strict', '--published-lmi', '3x3', '--trials', '1'])


def test_figure1_is_a_png(strict_runs, published_runs):
    for plot in (strict_runs[2], published_runs[3]):
        with open(plot, 'rb') as handle:
            assert handle.read(8) == PNG_SIGNATURE


def test_sweep_writes_json_and_png_next_to_the_main_outputs(tmp_path):
    plot = tmp_path / 'fig.png'
    report = run(tmp_path, 'main', '--mode', 'strict', '--trials', 2, '--gamma', 3,
                 '--plot', plot, '--sweep')
    check_invariants(report, 2)
    with open(tmp_path / 'main_sweep.json') as handle:
        sweep = json.load(handle)
    assert sweep['gammas'] == list(experiment.SWEEP_GAMMAS)
    assert [row['gamma'] for row in sweep['dc']] == list(experiment.SWEEP_GAMMAS)
    for row in sweep['dc']:
        assert sum(row['design_status'].values()) == 2
        assert row['stable_pct'] + row['no_design_pct'] <= 100.0
    with open(tmp_path / 'fig_sweep.png', 'rb') as handle:
        assert handle.read(8) == PNG_SIGNATURE


def test_departure_flag_outside_published_mode_is_refused(tmp_path, capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['--mode', 'strict', '--no-w-zero', '--trials', '1'])
    assert exit_info.value.code == 2
    assert '--no-w-zero' in capsys.readouterr().err


def test_bad_trials_is_refused(capsys):
    with pytest.raises(SystemExit) as exit_info:
        main(['--trials', '0'])
    assert exit_info.value.code == 2
    assert '--trials' in capsys.readouterr().err


def test_common_noise_rows_equal_single_simulations():
    model = make_model('paper_example')
    gains = np.array([[[-0.1, -1.0]], [[0.0, -2.5]], [[-0.6, -0.9]]])
    batch = experiment.simulate_gains(model, gains, np.random.default_rng(7))
    for row, K in enumerate(gains):
        with np.errstate(all='ignore'):
            single = simulate_closed_loop(model, K, experiment.STEPS, np.random.default_rng(7),
                                          bound=np.inf)
        np.testing.assert_array_equal(batch.X[row], single.X[0])
        np.testing.assert_array_equal(batch.U[row], single.U[0])


def test_nan_rule_counts_a_nan_run_as_stable_and_strict_rule_does_not():
    model = make_model('paper_example')
    gains = np.array([[[np.nan, np.nan]], [[5.0, 5.0]], [[-0.05, -2.8]]])
    run_ = experiment.simulate_gains(model, gains, np.random.default_rng(1))
    stable_nan, strict = experiment.closed_loop_verdicts(run_, nan_stable=True)
    stable_paper, strict_again = experiment.closed_loop_verdicts(run_, nan_stable=False)
    np.testing.assert_array_equal(strict, strict_again)
    np.testing.assert_array_equal(stable_paper, strict)
    # A NaN gain: NaN from step 1, no finite state reaches the bound.
    assert stable_nan[0] and not strict[0]
    # An explosive gain passes |x| >= 100 on finite states first: unstable under both.
    assert not stable_nan[1] and not strict[1]


def test_the_protocol_judges_by_the_models_failure_set():
    # The cart-pole under K = 0: the pole falls, yet every state stays far below the bound.
    model = make_model('mujoco_cartpole')
    run_ = experiment.simulate_gains(model, np.zeros((2, 1, 4)), np.random.default_rng(3))
    assert np.all(np.isfinite(run_.X)) and np.max(np.abs(run_.X)) < experiment.BOUND
    bound_only, _ = experiment.closed_loop_verdicts(run_)
    assert bound_only.all()
    stable, strictly = experiment.closed_loop_verdicts(run_, failure=experiment.failure_set(
        model))
    assert not stable.any() and not strictly.any()
    assert experiment.failure_set(model).limits_list() == model.state_limits
    assert experiment.failure_set(make_model('paper_example')).state_limits is None


def test_trial_randomness_depends_on_seed_and_index_only():
    model = make_model('paper_example')
    X, U = experiment.sample_grid(model, 5, 17)
    X_again, U_again = experiment.sample_grid(model, 5, 17)
    np.testing.assert_array_equal(X, X_again)
    np.testing.assert_array_equal(U, U_again)
    assert not np.array_equal(X, experiment.sample_grid(model, 5, 18)[0])
    assert X.shape == (500, 2) and U.shape == (500, 1)
    chunks = experiment.split_trials(1000, 2)
    assert [t for chunk in chunks for t in chunk] == list(range(1000))


def test_learned_vertices_design_without_the_plants_jacobians(monkeypatch):
    """Each trial learns its model from its grid's transitions; the plant only evaluates."""
    def no_jacobians(self, x, u):
        raise AssertionError('a learned design linearised the plant')

    protocol = experiment.prepare_protocol('soft', 0, (10.0,), vertices='learned')
    monkeypatch.setattr(experiment.make_model('paper_example').__class__, 'jacobians',
                        no_jacobians)
    outcome = experiment.run_trial(make_model('paper_example'), protocol, 1)
    assert outcome.dc[10.0].designed and outcome.robust.designed
    assert outcome.dc[10.0].basis == 'none'  # soft: neither certified nor validated
    with pytest.raises(AssertionError, match='linearised the plant'):
        experiment.run_trial(make_model('paper_example'),
                             experiment.prepare_protocol('soft', 0, (10.0,)), 1)


def test_the_certainty_equivalence_row_is_the_riccati_gain_of_the_trials_linear_fit():
    from dc_designer.core.identification import certainty_equivalence_gain
    model = make_model('paper_example')
    X, U = experiment.sample_grid(model, 0, 2)
    X_next = experiment.sample_transitions(model, X, U, 0, 2)
    design = experiment.certainty_equivalence_design(model, X, U, X_next)
    K, _, _ = certainty_equivalence_gain(X, U, X_next, model.Q, model.R)
    np.testing.assert_array_equal(design.K, K)
    outcome = experiment.run_trial(model, experiment.prepare_protocol('strict', 0, (10.0,)), 2)
    assert outcome.ce.designed and outcome.ce.basis == 'none'


def test_learned_vertices_are_refused_in_the_published_mode(capsys):
    with pytest.raises(SystemExit):
        main(['--mode', 'published', '--vertices', 'learned', '--trials', '1'])
    assert "--vertices learned: the published mode is the authors' notebook" in \
        capsys.readouterr().err


def test_the_protocol_runs_on_the_second_plant(tmp_path):
    """
    ``--model paper_actuator``: 4-state grids and gains; the trials simulate that plant.

    A trial's robust gain (stable on this plant in 19 of the first 20 trials), simulated
    independently on the plant with the trial's noise, has the verdict and cost of the
    trial's outcome.
    """
    report = run(tmp_path, 'actuator', '--model', 'paper_actuator', '--mode', 'soft',
                 '--vertices', 'learned', '--trials', '2', '--workers', '1')
    assert report['protocol']['model'] == 'paper_actuator'
    assert report['vertices'] == 'learned' and report['trials'] == 2
    assert np.shape(report['gains']['lqr']) == (1, 4)
    protocol = experiment.prepare_protocol('soft', 0, (10.0,), model_name='paper_actuator')
    plant = make_model('paper_actuator')
    outcome = experiment.run_trial(plant, protocol, 0)
    X, U = experiment.sample_grid(plant, 0, 0)
    assert X.shape == (experiment.GRID_POINTS, 4)
    design = experiment.design_gain(plant, X, U, protocol, 'robust', trial=0)
    assert design.designed and np.shape(design.K) == (1, 4)
    alone = experiment.simulate_gains(plant, design.K[None], experiment.trial_rng(0, 0, 1))
    stable, strictly = experiment.closed_loop_verdicts(alone)
    assert stable[0] and strictly[0] and outcome.robust.stable
    assert outcome.robust.cost == pytest.approx(float(alone.cost[0]))


@pytest.mark.parametrize('extra, message', [
    (['--mode', 'published'], '--model paper_actuator: --mode published and --plot'),
    (['--plot', 'f.png'], '--model paper_actuator: --mode published and --plot'),
    (['--model-params', '{a: 1}'], '--model-params: only used with a user model class')])
def test_the_paper_only_options_are_refused_on_another_plant(capsys, extra, message):
    with pytest.raises(SystemExit):
        main(['--model', 'paper_actuator', '--trials', '1'] + extra)
    assert message in capsys.readouterr().err
