"""
The ``bench`` tool: its premise (the data set), its arithmetic and its report's structure.

No timing threshold is asserted here: the speed goals are in the benchmark's output
(``targets``), not in the tests.
"""

import json

from dc_designer.core.acceptance import AcceptanceConfig
from dc_designer.harness import bench
from dc_designer.harness.acceptance_timing import measure_acceptance
from dc_plant.model.models import make_model
import numpy as np
import pytest

REQUIRED_KEYS = ('redesign_ms_median', 'redesign_ms_p90', 'cvxpy_ms_median',
                 'speedup_vs_cvxpy', 'loop_hz', 'loop_p50_ms', 'loop_p99_ms',
                 'loop_p99_ms_during_redesign', 'scaling', 'targets', 'acceptance',
                 'acceptance_worst_case_ms')
TARGET_NAMES = ('redesign_median_ms', 'speedup_vs_cvxpy', 'loop_hz', 'loop_p99_ms',
                'loop_p99_during_redesign', 'acceptance_test_worst_case',
                'learned_redesign_median_ms', 'bag_design_100k_ms', 'rollout_cartpole_ms')


@pytest.fixture(scope='module')
def model():
    return make_model('paper_example')


def test_benchmark_data_set_is_strictly_feasible_with_35_to_45_vertices(model):
    X, U = bench.paper_dataset()
    assert X.shape == (500, 2) and U.shape == (500, 1)
    info = bench.check_feasible_dataset(X, U, model)
    assert 35 <= info['n_vertices'] <= 45
    assert info['status'] == 'optimal' and info['certified']
    assert info['strict_margin'] > 0 and info['max_spectral_radius'] < 1


def test_larger_data_sets_extend_the_benchmark_one():
    X, U = bench.paper_dataset()
    X_big, U_big = bench.paper_dataset(5000)
    np.testing.assert_array_equal(X_big[:500], X)
    np.testing.assert_array_equal(U_big[:500], U)


def test_premise_check_refuses_wrong_vertex_counts_and_infeasible_data(model):
    X, U = bench.paper_dataset()
    with pytest.raises(bench.BenchError, match='hull vertices'):
        bench.check_feasible_dataset(X, U, model, vertex_range=(50, 60))
    # The paper's Monte Carlo scale: some input gains B_i are negative, no common gain.
    X, U = bench.paper_dataset(scale=0.7)
    with pytest.raises(bench.BenchError, match='not feasible'):
        bench.check_feasible_dataset(X, U, model)


def test_summary_statistics():
    values = list(range(1, 101))
    stats = bench.summary(values)
    assert stats['n'] == 100 and stats['median'] == pytest.approx(50.5)
    assert stats['p90'] == pytest.approx(np.percentile(values, 90))
    assert stats['min'] == 1 and stats['max'] == 100
    assert bench.summary([])['median'] is None


def test_redesign_measurement_quick(model):
    out = bench.measure_redesign(bench.QUICK_REPEATS, bench.CVXPY_QUICK_REPEATS, model)
    for backend, repeats in (('clarabel', bench.QUICK_REPEATS),
                             ('cvxpy', bench.CVXPY_QUICK_REPEATS)):
        entry = out[backend]
        assert entry['n'] == repeats and entry['status'] == 'optimal'
        assert 0 < entry['min'] <= entry['median'] <= entry['p90'] <= entry['max']
        assert entry['phases_ms']['solve'] > 0
    assert out['speedup_vs_cvxpy'] == pytest.approx(out['cvxpy']['median']
                                                    / out['clarabel']['median'])
    assert 35 <= out['dataset']['n_vertices'] <= 45


def test_synthetic_vertex_example_is_stable():
    for n_x in (2, 6):
        A, B, stats, weights = bench.synthetic_vertex_example(n_x)
        assert A.shape == (bench.SCALING_VERTICES, n_x, n_x)
        assert B.shape == (bench.SCALING_VERTICES, n_x, max(1, n_x // 4))
        assert np.max(np.abs(np.linalg.eigvals(A))) < 1
        assert stats.Gamma.shape == (n_x + B.shape[2],) * 2


def test_scaling_rows_quick_and_cvxpy_skipped_beyond_the_budget(model):
    rows = bench.scaling_rows(samples=(500,), state_dims=(2,), repeats=2, model=model)
    assert [row['case'] for row in rows] == ['samples', 'state_dim']
    for row in rows:
        assert row['clarabel']['n'] == 2 and row['clarabel']['status'] == 'optimal'
        assert row['cvxpy']['n'] == 2 and row['cvxpy']['status'] == 'optimal'
        assert row['ratio'] == pytest.approx(row['cvxpy']['median'] / row['clarabel']['median'])
    rows = bench.scaling_rows(samples=(500,), state_dims=(), repeats=3, budget_s=1e-4,
                              model=model)
    assert 'skipped' in rows[0]['cvxpy'] and rows[0]['ratio'] is None
    assert rows[0]['clarabel']['n'] == 1  # the default backend runs as often as fits


def test_stamp_is_read_from_the_serialised_message():
    from rclpy.serialization import serialize_message
    from sensor_msgs.msg import JointState

    message = JointState()
    message.header.stamp.sec, message.header.stamp.nanosec = 12345, 600000000
    message.position = [1.0, 2.0]
    assert bench.cdr_stamp_ns(serialize_message(message)) == 12345 * 10 ** 9 + 600000000


def test_loop_statistics_rate_latency_and_window():
    dt = bench.PLANT_DT_NS
    state_ns = {k * dt: 1_000_000 * k for k in range(11)}           # one step per ms
    input_ns = {k * dt: 1_000_000 * k + 250_000 for k in range(10)}  # answered in 0.25 ms
    stats = bench.loop_statistics(state_ns, input_ns, first_key=2 * dt)
    assert stats['steps'] == 9 and stats['hz'] == pytest.approx(1000.0)
    assert stats['latency']['median'] == pytest.approx(0.25)
    assert stats['unanswered'] == 1
    window = bench.loop_statistics(state_ns, input_ns, window_ns=(3_000_000, 5_000_000))
    assert window['steps'] == 3
    assert bench.steady_start_key(state_ns, {5 * dt: 0}, warmup=2) == 7 * dt
    with pytest.raises(bench.BenchError):
        bench.steady_start_key(state_ns, {}, warmup=2)


def test_targets_compare_with_their_bounds():
    results = {'redesign_ms_median': 12.0, 'speedup_vs_cvxpy': 7.9, 'loop_hz': 1000.0,
               'loop_p99_ms': 2.0, 'loop_p99_ms_during_redesign': 2.5}
    targets = bench.evaluate_targets(results)
    assert set(targets) == set(TARGET_NAMES)
    assert targets['redesign_median_ms']['met'] and not targets['speedup_vs_cvxpy']['met']
    assert targets['loop_hz']['met'] and targets['loop_p99_ms']['met']
    assert not targets['loop_p99_during_redesign']['met']  # 2.5 > 1.2 * 2.0
    results['loop_p99_ms_during_redesign'] = 2.4
    assert bench.evaluate_targets(results)['loop_p99_during_redesign']['met']
    assert not bench.evaluate_targets({})['loop_hz']['met']
    assert not targets['acceptance_test_worst_case']['met']  # not measured
    results['acceptance_worst_case_ms'] = 999.0
    assert bench.evaluate_targets(results)['acceptance_test_worst_case']['met']
    assert not targets['learned_redesign_median_ms']['met']  # not measured
    results['learned_redesign_ms_median'] = 31.0
    assert not bench.evaluate_targets(results)['learned_redesign_median_ms']['met']
    assert not targets['bag_design_100k_ms']['met']  # not measured
    results['bag_design_ms_median'] = 1999.0
    assert bench.evaluate_targets(results)['bag_design_100k_ms']['met']


def test_acceptance_timing_counts_the_batches_of_the_test():
    config = AcceptanceConfig(rollouts=20, horizon=100)
    timing = measure_acceptance(2, config)
    assert timing['rollouts'] == 20 and timing['horizon'] == 100
    assert timing['worst_case_ms'] == pytest.approx(6 * timing['batch_ms'])
    # The design gain beats K0 = [-0.1, -1] at alpha = 1: incumbent, one step, validation.
    assert timing['test_alpha'] == 1.0 and timing['test_batches'] == 3
    assert timing['test_ms'] > 0


def test_quick_run_with_the_loop_writes_the_json(tmp_path, capsys):
    """The executable's whole --quick run: redesign, both loops (processes), scaling."""
    path = tmp_path / 'bench.json'
    status = bench.main(['--quick', '--json', str(path)])
    captured = capsys.readouterr()
    assert status == 0, captured.err[-3000:]
    results = json.loads(path.read_text())
    for key in REQUIRED_KEYS:
        assert key in results, key
    assert results['speedup_vs_cvxpy'] == pytest.approx(results['cvxpy_ms_median']
                                                        / results['redesign_ms_median'])
    assert results['redesign_ms_median'] > 0 and results['cvxpy_ms_median'] > 0
    assert results['loop_hz'] > 0
    assert 0 < results['loop_p50_ms'] <= results['loop_p99_ms']
    # However loaded the machine, the loop ran on until steps fell inside the redesigns.
    during = results['loop_during_redesign']
    assert during['during_redesign']['steps'] >= bench.MIN_STEPS_DURING_REDESIGN
    assert results['loop_p99_ms_during_redesign'] > 0
    assert during['redesigns']['count'] >= 1
    for name in TARGET_NAMES:
        assert set(results['targets'][name]) == {'target', 'measured', 'met'}
    assert {row['case'] for row in results['scaling']} == {'samples', 'state_dim'}
    table = captured.out
    assert 'speedup_vs_cvxpy' in table and 'targets:' in table


def test_bags_only_quick_writes_the_bag_measurement(tmp_path, capsys):
    path = tmp_path / 'bags.json'
    assert bench.main(['--bags-only', '--quick', '--json', str(path)]) == 0
    out = json.loads(path.read_text())
    bags = out['bag_design']
    assert bags['n_pairs'] == bench.QUICK_BAG_PAIRS == bags['pairs']
    assert bags['messages'] >= 2 * bags['n_pairs'] and bags['method'] == 'vectorised'
    for key in ('total', 'read_pair', 'design', 'floor', 'design_soft', 'total_soft'):
        assert bags[key]['n'] == 1 and bags[key]['median'] > 0
    assert bags['total']['median'] >= bags['read_pair']['median']
    assert bags['status_soft'] == 'optimal'
    assert set(out['targets']) == {'bag_design_100k_ms'}
    assert 'design BAG median' in capsys.readouterr().out


def test_rollouts_only_quick_times_the_engine_beside_the_paper_example(tmp_path, capsys):
    path = tmp_path / 'rollouts.json'
    assert bench.main(['--rollouts-only', '--quick', '--json', str(path)]) == 0
    out = json.loads(path.read_text())
    rollouts = out['rollouts']
    assert rollouts['trials'] == bench.QUICK_ROLLOUT_TRIALS
    assert rollouts['steps'] == bench.QUICK_ROLLOUT_STEPS
    assert rollouts['threads_agree'] is True
    for name, case in rollouts['cases'].items():
        assert case['n'] == 1 and case['median'] > 0
        assert case['stable_pct'] == 100.0, name
    assert out['rollout_cartpole_ms_median'] == rollouts['cartpole_ms'] > 0
    assert set(out['targets']) == {'rollout_cartpole_ms'}
    assert 'MuJoCo cart-pole rollouts' in capsys.readouterr().out
