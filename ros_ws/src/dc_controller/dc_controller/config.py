"""
The controller node's parameters: the schema and the validated configuration (no rclpy).

:data:`CONTROLLER_PARAMETERS` is the declarative table the node declares (with the common
``executor`` and ``cpu_affinity``); :func:`controller_config` checks a whole set of values,
including the sizes ``K`` and ``V`` must have for ``n_x`` and ``n_u``. ``K``, ``V``,
``gain_bound`` and ``state_bound`` may change at run time (:func:`check_runtime`).
"""

from dataclasses import dataclass

from dc_common.parameters import (check_values, floats, integer, limits_parameters, number,
                                  operating_point, operating_point_parameters, ParameterError)
from dc_common.validation import check_bound
from dc_controller.gain import GainError, parse_covariance, validate_gain
from dc_controller.supervisor import supervisor_config, SUPERVISOR_PARAMETERS, SupervisorConfig
import numpy as np

CONTROLLER_PARAMETERS = (
    integer('n_x', 2, 'state dimension the gain and the states are checked against',
            minimum=1, read_only=True),
    integer('n_u', 1, 'input dimension the gain is checked against', minimum=1,
            read_only=True),
    floats('K', 'gain in force, n_u*n_x values row-major (empty: zeros); a gain accepted '
           'from /dc/gain is written back here', finite=False),
    floats('V', 'exploration covariance: n_u diagonal or n_u*n_u row-major values',
           default=(0.05,)),
    integer('seed', 0, 'seed of the exploration noise', read_only=True),
    number('gain_bound', 1e3, 'largest admissible |K_ij|', 'a positive finite number'),
    number('state_bound', 1e6, 'largest credible |x_i|; a larger state gets no input',
           'a positive finite number'),
    floats('u_min', 'actuator lower limits, n_u values (empty: none): inputs are clipped to '
           '[u_min, u_max] before they are published', read_only=True, finite=False),
    floats('u_max', 'actuator upper limits, n_u values (empty: none)', read_only=True,
           finite=False),
) + operating_point_parameters() + SUPERVISOR_PARAMETERS
RUNTIME_PARAMETERS = tuple(spec.name for spec in CONTROLLER_PARAMETERS if not spec.read_only)
_SPECS = {spec.name: spec for spec in CONTROLLER_PARAMETERS}


@dataclass(frozen=True)
class ControllerConfig:
    """Validated parameters of the controller node (see :func:`controller_config`)."""

    n_x: int
    n_u: int
    K: np.ndarray
    V: np.ndarray
    seed: int
    gain_bound: float
    state_bound: float
    supervisor: SupervisorConfig
    limits: tuple = None
    x_eq: np.ndarray = None
    u_eq: np.ndarray = None


def _gain(K, n_x, n_u, gain_bound):
    """Return the checked gain (zeros for an empty ``K``), naming ``K`` when refused."""
    if K.size == 0:
        K = np.zeros(n_u * n_x)
    try:
        return validate_gain(K, n_x, n_u, gain_bound)
    except GainError as error:
        raise ParameterError('K', str(error)) from None


def _covariance(V, n_u):
    try:
        return parse_covariance(V, n_u)
    except ValueError as error:
        raise ParameterError.wrap('V', error) from None


def controller_config(values):
    """
    Check the controller node's parameters and return them as a :class:`ControllerConfig`.

    Raises
    ------
    ParameterError
        The first invalid parameter, with what was expected and what was found.

    """
    checked = check_values(CONTROLLER_PARAMETERS, values)
    n_x, n_u = checked['n_x'], checked['n_u']
    x_eq, u_eq = operating_point(checked['x_eq'], checked['u_eq'], n_x, n_u)
    return ControllerConfig(x_eq=x_eq, u_eq=u_eq, n_x=n_x, n_u=n_u,
                            K=_gain(checked['K'], n_x, n_u, checked['gain_bound']),
                            V=_covariance(checked['V'], n_u), seed=checked['seed'],
                            gain_bound=checked['gain_bound'], state_bound=checked['state_bound'],
                            supervisor=supervisor_config(checked, n_x, n_u),
                            limits=limits_parameters(checked['u_min'], checked['u_max'], n_u))


def check_runtime(name, value, n_u):
    """
    Return the checked value of the run-time parameter ``name``.

    ``K`` is returned as the flat float array (the gain state checks it against its bound);
    ``V`` as the covariance matrix; the bounds as floats.

    Raises
    ------
    ParameterError
        An invalid value (read-only parameters are refused by rclpy before this).

    """
    value = _SPECS[name].validate(value)
    if name == 'V':
        return _covariance(value, n_u)
    if name in ('gain_bound', 'state_bound'):
        return check_bound(name, value)
    return value
