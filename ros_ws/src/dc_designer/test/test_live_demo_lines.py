"""The live demo's lines say on what basis each gain went out, and the bound behind it."""

from dc_designer.core.redesign import publish_statement
from dc_designer.harness.live_demo import Demo

VALIDATION = {'rollouts': 300, 'horizon': 1000, 'diverged': 0, 'divergence_upper': 0.00994,
              'confidence': 0.95, 'model': 'paper_example model', 'starts': 'x0', 'bound': 100}


def row(**fields):
    base = {'iteration': 2, 'first_step': 500, 'stop_step': 1000,
            'gain_in_force': [[0.0, 0.0]], 'cost': 9.5, 'max_abs_x': 4.0, 'plant_restarts': 0,
            'samples': 1000, 'n_samples': 1000, 'n_vertices': 30, 'status': 'optimal',
            'success': True, 'K': [[-0.1, -1.5]], 'divergence': 2.5,
            'K_published': [[-0.1, -1.5]], 'accept_alpha': 1.0, 'reason': None,
            'not_published': None}
    base.update(fields)
    return base


def test_a_validated_gain_prints_its_bound():
    body = {'publish_basis': 'validation', 'publish_validation': VALIDATION}
    statement = publish_statement(body)
    assert statement == ('validated: 0 of 300 rollouts diverged, divergence probability <= '
                         '0.00994 at 95 %')
    text = Demo.format_row(row(publish_basis='validation', statement=statement))
    assert 'acceptance test took alpha 1' in text
    assert text.endswith('published on validation: ' + statement)


def test_a_certified_gain_names_its_scope_and_a_held_back_gain_says_why():
    body = {'publish_basis': 'certificate', 'certified_scope': 'full hull (all 500 points)'}
    assert publish_statement(body) == 'certified on full hull (all 500 points)'
    held = {'publish_basis': 'none', 'not_published': 'the gain has no certificate'}
    assert publish_statement(held) == 'the gain has no certificate'
    text = Demo.format_row(row(success=False, not_published=held['not_published']))
    assert 'REFUSED, no gain published' in text and 'the gain has no certificate' in text
    assert publish_statement({'publish_basis': 'user_override'}).startswith(
        'published on request (publish_unproven)')


def test_approve_makes_the_designer_propose():
    from dc_designer.harness.live_demo import build_parser, demo_parameters
    shipped = {'plant': {'model': 'paper_example'}, 'controller': {}, 'designer': {}}
    params = demo_parameters(build_parser().parse_args(['--approve']), shipped, 'out')
    assert params['designer']['publish'] == 'approve'
    params = demo_parameters(build_parser().parse_args([]), shipped, 'out')
    assert 'publish' not in params['designer']


def test_supervise_turns_the_controllers_supervisor_on():
    from dc_designer.harness.live_demo import build_parser, demo_parameters
    shipped = {'plant': {'model': 'paper_example'}, 'controller': {}, 'designer': {}}
    params = demo_parameters(build_parser().parse_args(['--supervise']), shipped, 'out')
    assert params['controller']['supervise'] is True
    assert params['controller']['supervise_state_bound'] == 50.0


def test_a_gain_that_saturates_often_says_so():
    body = {'publish_basis': 'validation',
            'publish_validation': dict(VALIDATION, saturated=0.35, saturates_often=True)}
    assert publish_statement(body).endswith('the gain saturates often (an input at its '
                                            'limit on 35 % of the steps)')
    body['publish_validation'] = dict(VALIDATION, saturated=0.02, saturates_often=False)
    assert 'saturates' not in publish_statement(body)


def test_another_model_brings_its_weights_period_and_cautious_gain():
    from dc_designer.core.identification import cautious_gain
    from dc_designer.harness.live_demo import build_parser, demo_parameters
    from dc_plant.model.models import make_model
    import numpy as np
    shipped = {'plant': {'model': 'paper_example', 'dt': 0.1, 'W': [0.2, 0.0, 0.0, 0.1]},
               'controller': {'n_x': 2, 'n_u': 1, 'K': [0.0, 0.0], 'V': [0.05]},
               'designer': {'model': 'paper_example', 'Q': [1.0, 0.0, 0.0, 0.5], 'R': [1.0],
                            'V': [0.05], 'W': [0.2, 0.0, 0.0, 0.1]}}
    params = demo_parameters(build_parser().parse_args(['--model', 'mujoco_cartpole']),
                             shipped, 'out')
    model = make_model('mujoco_cartpole')
    plant, controller, designer = params['plant'], params['controller'], params['designer']
    assert plant['model'] == designer['model'] == 'mujoco_cartpole'
    assert plant['dt'] == model.dt == 0.04 and 'W' not in plant
    assert (controller['n_x'], controller['n_u']) == (4, 1)
    np.testing.assert_array_equal(controller['K'], np.ravel(cautious_gain(model)))
    for name in 'QRVW':
        np.testing.assert_array_equal(designer[name], np.ravel(getattr(model, name)))
    # The cautious gain stabilises the linearisation it was designed on.
    A, B = model.jacobians(np.zeros((1, 4)), np.zeros((1, 1)))
    K = np.reshape(controller['K'], (1, 4))
    assert np.max(np.abs(np.linalg.eigvals(A[0] + B[0] @ K))) < 1.0
    given = demo_parameters(build_parser().parse_args(['--model', 'mujoco_cartpole', '--K0',
                                                       '1,30,2,7']), shipped, 'out')
    assert given['controller']['K'] == [1.0, 30.0, 2.0, 7.0]
    assert demo_parameters(build_parser().parse_args([]), shipped, 'out')['plant'] == \
        shipped['plant']
