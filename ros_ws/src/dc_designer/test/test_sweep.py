"""The ``sweep`` CLI: rows checked by re-simulation, the aggregate, resume, bad settings."""

import json
import math
import os

from dc_designer.experiments import protocol as paper_protocol
from dc_designer.experiments import sweep
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np
import pytest

# A small grid: one plant, the soft relaxation on the Jacobians (every trial has gains).
SMALL = ['--models', 'paper_example', '--gammas', '1,10', '--relaxations', 'soft',
         '--vertices', 'jacobians', '--formulations', 'robust,dc,ce', '--trials', '4',
         '--quiet']


def settled(rows):
    """Return the rows without the wall-time columns (what must not depend on the run)."""
    return [{key: value for key, value in row.items() if key not in sweep.TIMING_COLUMNS}
            for row in rows]


def run(directory, *options):
    return sweep.main(['--out', str(directory)] + SMALL + list(options))


def test_each_row_is_its_gain_simulated_again_on_the_trials_noise():
    cell = ('paper_example', 'soft', 'jacobians', 3)
    result = sweep.run_sweep_task(cell, 0, 3, (10.0,), ('robust', 'dc', 'ce'))
    assert result['code'] == sweep.code_identity()
    rows = result['rows']
    assert len(rows) == 3 * 3
    model = make_model('paper_example')
    designed = [row for row in rows if row['designed']]
    assert len(designed) >= 6
    for row in designed:
        K = np.array(row['K'], dtype=float)
        rng = paper_protocol.trial_rng(3, row['trial'], 1)
        with np.errstate(all='ignore'):
            again = simulate_closed_loop(model, K[None], paper_protocol.STEPS,
                                         paper_protocol.CommonNoise(rng), trials=1,
                                         bound=np.inf)
        stable = bool(np.all(np.isfinite(again.X))
                      and np.max(np.abs(again.X)) < paper_protocol.BOUND)
        assert row['stable'] == stable
        if stable:
            assert row['cost'] == pytest.approx(float(again.cost[0]), rel=1e-9)
        else:
            assert math.isnan(row['cost'])
    assert {row['formulation'] for row in rows} == {'robust', 'dc', 'ce'}
    assert all(row['design_s'] > 0 and row['simulate_s'] > 0 for row in designed)


def test_the_aggregate_counts_and_medians():
    def row(stable, cost, designed='true'):
        return {'model': 'm', 'relaxation': 'soft', 'vertices': 'jacobians',
                'formulation': 'dc', 'gamma': '10.0', 'stable': stable, 'cost': cost,
                'designed': designed, 'certified': 'false', 'design_s': '0.5'}

    table = sweep.aggregate([row('true', '2.0'), row('true', '4.0'), row('false', 'nan'),
                             row('false', 'nan', designed='false')])
    assert len(table) == 1
    line = table[0]
    assert (line['trials'], line['designed_pct'], line['stable_pct']) == (4, 75.0, 50.0)
    assert line['median_cost'] == 3.0 and line['cost_trials'] == 2
    assert line['stable_se_pp'] == pytest.approx(100 * math.sqrt(0.25 / 4))
    assert line['median_design_s'] == 0.5


def test_workers_and_chunks_do_not_change_the_table(tmp_path):
    assert run(tmp_path / 'one', '--chunk', '2') == 0
    assert run(tmp_path / 'two', '--chunk', '1', '--workers', '2') == 0
    one = sweep.read_rows(tmp_path / 'one' / 'trials.csv')
    two = sweep.read_rows(tmp_path / 'two' / 'trials.csv')
    assert len(one) == 4 * (1 + 2 + 1)
    assert settled(one) == settled(two)
    aggregate = (tmp_path / 'one' / 'aggregate.md').read_text()
    assert '| paper_example | soft | jacobians | dc | 10.0 | 4 |' in aggregate
    assert (tmp_path / 'one' / 'sweep.png').stat().st_size > 10000


def test_a_resumed_sweep_computes_only_the_missing_tasks(tmp_path, capsys):
    directory = tmp_path / 'sweep'
    assert run(directory, '--chunk', '2') == 0
    before = sweep.read_rows(directory / 'trials.csv')
    parts = sorted(os.listdir(directory / 'parts'))
    assert len(parts) == 2
    kept = directory / 'parts' / parts[0]
    kept_stat = kept.stat()
    os.unlink(directory / 'parts' / parts[1])  # as if the run had stopped before it
    os.unlink(directory / 'trials.csv')
    capsys.readouterr()
    assert run(directory, '--chunk', '2') == 0
    assert '1 already in %s, computing 1 (2 trials)' % directory in capsys.readouterr().err
    assert (kept.stat().st_ino, kept.stat().st_mtime_ns) == (kept_stat.st_ino,
                                                             kept_stat.st_mtime_ns)
    after = sweep.read_rows(directory / 'trials.csv')
    assert settled(after) == settled(before)
    # The kept task was not computed again: even its wall times are the first run's.
    half = len(before) // 2
    assert after[:half] == before[:half]


def test_a_part_file_cut_short_is_computed_again(tmp_path):
    directory = tmp_path / 'sweep'
    assert run(directory, '--chunk', '2') == 0
    part = directory / 'parts' / sorted(os.listdir(directory / 'parts'))[1]
    lines = part.read_text().splitlines(keepends=True)
    part.write_text(''.join(lines[:3]))
    settings = json.loads((directory / 'sweep.json').read_text())
    settings = sweep.check_settings({key: settings[key] for key in sweep.SETTINGS})
    tasks = sweep.tasks_of(settings, sweep.cells_of(settings)[0])
    holder = sweep.SweepDirectory(str(directory), settings)
    assert [holder.done(task) for task in tasks] == [True, False]


def test_a_directory_of_another_sweep_is_refused_naming_the_setting(tmp_path, capsys):
    directory = tmp_path / 'sweep'
    assert run(directory, '--chunk', '2', '--trials', '2') == 0
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        sweep.main(['--out', str(directory), '--models', 'paper_example', '--gammas', '1',
                    '--relaxations', 'soft', '--vertices', 'jacobians', '--formulations',
                    'robust,dc,ce', '--trials', '2', '--chunk', '2', '--quiet'])
    assert stop.value.code == 2
    assert 'other settings (gammas: [1.0, 10.0] there, [1.0] here)' in capsys.readouterr().err


def test_rows_of_other_code_are_refused_not_mixed(tmp_path, capsys):
    directory = tmp_path / 'sweep'
    assert run(directory, '--chunk', '2', '--trials', '2') == 0
    manifest = directory / 'sweep.json'
    record = json.loads(manifest.read_text())
    assert record['code'] == sweep.code_identity()
    settings = sweep.check_settings({key: record[key] for key in sweep.SETTINGS})
    holder = sweep.SweepDirectory(str(directory), settings)
    task = sweep.tasks_of(settings, sweep.cells_of(settings)[0])[0]
    before = (directory / 'parts' / sweep.task_file(task)).read_text()
    other = dict(record['code'], sources_sha256='0' * 64)
    with pytest.raises(sweep.SweepError, match='computed by other code'):
        holder.save(task, {'rows': [], 'code': other})
    assert (directory / 'parts' / sweep.task_file(task)).read_text() == before
    record['code'] = other
    manifest.write_text(json.dumps(record))
    capsys.readouterr()
    with pytest.raises(SystemExit) as stop:
        run(directory, '--chunk', '2', '--trials', '2')
    assert stop.value.code == 2
    assert 'holds rows computed by other code' in capsys.readouterr().err


@pytest.mark.parametrize('options, message', [
    (['--relaxations', 'soft,bogus'], 'relaxations: expected values among'),
    (['--gammas', '1,-1'], 'gammas: expected finite numbers >= 0'),
    (['--formulations', 'dc,dc'], 'formulations: expected distinct values'),
    (['--models', 'no_such_plant'], 'models: '),
    (['--seeds', '0,-2'], 'expected comma-separated integers >= 0'),
    (['--trials', '0'], 'expected an integer >= 1'),
])
def test_bad_settings_are_refused_naming_them(tmp_path, capsys, options, message):
    with pytest.raises(SystemExit) as stop:
        sweep.main(['--out', str(tmp_path / 'sweep'), '--quiet'] + options)
    assert stop.value.code == 2
    assert message in capsys.readouterr().err


def test_an_unusable_directory_is_refused_naming_it(tmp_path, capsys):
    blocker = tmp_path / 'a_file'
    blocker.write_text('not a directory')
    with pytest.raises(SystemExit) as stop:
        run(blocker / 'sweep')
    assert stop.value.code == 2
    assert '--out %s: cannot use the directory' % (blocker / 'sweep') in capsys.readouterr().err


def test_a_grid_with_no_runnable_cell_is_refused_and_writes_nothing(tmp_path, capsys):
    with pytest.raises(SystemExit) as stop:
        sweep.main(['--out', str(tmp_path / 'sweep'), '--relaxations', 'scenario',
                    '--vertices', 'learned', '--models', 'paper_example', '--quiet'])
    assert stop.value.code == 2
    assert 'no cell of the grid can run' in capsys.readouterr().err
    assert not (tmp_path / 'sweep').exists()


def test_a_combination_the_protocol_refuses_is_skipped_with_its_reason():
    settings = sweep.check_settings(dict(sweep.DEFAULTS, relaxations=('scenario', 'soft')))
    cells, skipped = sweep.cells_of(settings)
    assert {(item['relaxation'], item['vertices']) for item in skipped} == {
        ('scenario', 'learned')}
    assert all('scenario' in item['reason'] for item in skipped)
    assert len(cells) == 2 * 3
