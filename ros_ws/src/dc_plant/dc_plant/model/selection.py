"""
Which model a node runs: the ``model`` and ``model_params`` parameters (no rclpy).

The plant node and the designer node declare the same two parameters (a built-in name or a
user class ``'package.module:ClassName'``, and its constructor's arguments); both take their
specs and the user model they name from here, below either node's configuration.
"""

from dc_common.parameters import ParameterError, ParameterSpec
from dc_plant.model.models import (check_model_name, is_user_model, make_model,
                                   MODEL_NAMES_TEXT, parse_model_params)
import numpy as np

PARAMS_DESCRIPTION = ('constructor arguments of a user model class, a YAML mapping as a '
                      "string (e.g. '{mass: 2.0}')")


def model_parameters(description):
    """
    Return the specs of ``model`` and ``model_params`` (plant node and designer).

    ``model`` is a built-in name or a user class ``'package.module:ClassName'``;
    ``model_params`` the keyword arguments of the user class's constructor, a YAML mapping
    as a string (``docs/plant_models.md``).
    """
    def check_params(value):
        if not isinstance(value, str):
            raise ValueError('expected a YAML mapping as a string but found %r' % (value,))
        parse_model_params(value)
        return value
    return (ParameterSpec('model', 'paper_example', '%s: %s' % (description, MODEL_NAMES_TEXT),
                          'string', check_model_name, True),
            ParameterSpec('model_params', '', PARAMS_DESCRIPTION, 'string', check_params, True))


def user_model(name, params_text, linear_A, linear_B):
    """
    Return the model of ``model`` and ``model_params``, or ``None`` for a built-in name.

    Raises
    ------
    ParameterError
        ``model_params`` with a built-in model, ``linear.*`` with a user model, or a user
        class that does not load, construct or keep the contract.

    """
    if not is_user_model(name):
        if str(params_text).strip():
            raise ParameterError('model_params', 'only used with a user model class; '
                                 'expected it empty with model %r' % name)
        return None
    for parameter, array in (('linear.A', linear_A), ('linear.B', linear_B)):
        if np.asarray(array).size:
            raise ParameterError(parameter, "only used with model 'linear'; expected it "
                                 'empty with model %r' % name)
    try:
        return make_model(name, **parse_model_params(params_text))
    except ValueError as error:
        raise ParameterError('model', str(error)) from None
