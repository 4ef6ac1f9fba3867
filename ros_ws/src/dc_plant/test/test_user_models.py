"""User plant classes loaded by name: ``model: 'package.module:ClassName'``."""

import sys
import textwrap

from dc_common.parameters import ParameterError
from dc_plant.config import plant_config
from dc_plant.examples.pendulum import DampedPendulum
from dc_plant.model.models import (check_model, check_model_name, make_model,
                                   parse_model_params)
import numpy as np
import pytest

PENDULUM = 'dc_plant.examples.pendulum:DampedPendulum'


@pytest.fixture
def user_package(tmp_path, monkeypatch):
    """Return the name of a module of the user's own, importable from ``tmp_path``."""
    (tmp_path / 'my_robot_models.py').write_text(textwrap.dedent("""
        import numpy as np
        from dc_plant.model.models import PlantModel

        class Cart(PlantModel):
            name = 'cart'
            n_x, n_u = 2, 1

            def __init__(self, mass=1.0):
                self.mass = mass
                self.Q, self.R = np.eye(2), np.eye(1)
                self.V, self.W = 0.1 * np.eye(1), 0.01 * np.eye(2)

            def drift(self, x, u):
                return np.stack([x[..., 0] + 0.1 * x[..., 1],
                                 x[..., 1] + 0.1 * u[..., 0] / self.mass], axis=-1)

            def jacobians(self, x, u):
                batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
                A = np.broadcast_to([[1.0, 0.1], [0.0, 1.0]], batch + (2, 2)).copy()
                B = np.broadcast_to([[0.0], [0.1 / self.mass]], batch + (2, 1)).copy()
                return A, B

        class WrongShapes(Cart):
            def drift(self, x, u):
                return x[..., :1]

        class NotAModel:
            pass
        """))
    monkeypatch.syspath_prepend(str(tmp_path))
    yield 'my_robot_models'
    sys.modules.pop('my_robot_models', None)


def test_a_user_class_loads_with_its_constructor_arguments(user_package):
    model = make_model(user_package + ':Cart', **parse_model_params('{mass: 2.0}'))
    assert model.mass == 2.0 and (model.n_x, model.n_u) == (2, 1)
    np.testing.assert_allclose(model.step(np.zeros(2), np.ones(1)), [0.0, 0.05])


@pytest.mark.parametrize('name, params, message', [
    ('no_such_package.models:Cart', '', "cannot import module 'no_such_package.models'"),
    ('{pkg}:Missing', '', "has no attribute 'Missing'"),
    ('{pkg}:NotAModel', '', 'expected a subclass of dc_plant.model.models.PlantModel'),
    ('{pkg}:WrongShapes', '', 'drift at x = 0, u = 0: expected shape (2,) but found (1,)'),
    ('{pkg}:Cart', '{weight: 2.0}', "constructing it with model_params {'weight': 2.0} raised "
                                    'TypeError'),
])
def test_a_user_class_that_fails_is_refused_saying_why(user_package, name, params, message):
    with pytest.raises(ValueError) as error:
        make_model(name.format(pkg=user_package), **parse_model_params(params))
    assert message in str(error.value)


@pytest.mark.parametrize('text, message', [
    ('[1, 2]', 'expected a YAML mapping of argument names to values'),
    ('{a: [1, 2', 'expected a YAML mapping but the text does not parse'),
])
def test_model_params_must_be_a_yaml_mapping(text, message):
    with pytest.raises(ValueError, match=message.replace('[', r'\[')):
        parse_model_params(text)
    assert parse_model_params('') == {} and parse_model_params('{}') == {}


def test_a_model_name_is_a_built_in_or_a_class_path():
    assert check_model_name('paper_example') == 'paper_example'
    assert check_model_name(PENDULUM) == PENDULUM
    for bad in ('pendulum', 'dc_plant.examples.pendulum', 'a-b:C', ':C', 'a:'):
        with pytest.raises(ValueError, match="or a class 'package.module:ClassName'"):
            check_model_name(bad)


def test_the_plant_node_parameters_build_a_user_model():
    config = plant_config({'model': PENDULUM, 'model_params': '{mass: 2.0, noise: 0.0}'})
    model = config.build_model()
    assert isinstance(model, DampedPendulum) and model.mass == 2.0
    np.testing.assert_array_equal(config.W, np.zeros((2, 2)))
    with pytest.raises(ParameterError, match='model_params: only used with a user model'):
        plant_config({'model': 'paper_example', 'model_params': '{mass: 2.0}'})
    with pytest.raises(ParameterError, match="linear.A: only used with model 'linear'"):
        plant_config({'model': PENDULUM, 'linear.A': [1.0]})
    with pytest.raises(ParameterError, match='model: .*mass: expected a positive number'):
        plant_config({'model': PENDULUM, 'model_params': '{mass: -1}'})


def test_the_pendulum_jacobians_match_finite_differences():
    model = DampedPendulum(mass=1.5, length=0.8)
    check_model(model)
    rng = np.random.default_rng(0)
    x, u = rng.normal(size=(5, 2)), rng.normal(size=(5, 1))
    A, B = model.jacobians(x, u)
    step = 1e-6
    for k in range(2):
        shift = np.zeros(2)
        shift[k] = step
        numeric = (model.drift(x + shift, u) - model.drift(x - shift, u)) / (2 * step)
        np.testing.assert_allclose(A[:, :, k], numeric, atol=1e-7)
    numeric = (model.drift(x, u + step) - model.drift(x, u - step)) / (2 * step)
    np.testing.assert_allclose(B[:, :, 0], numeric, atol=1e-7)
