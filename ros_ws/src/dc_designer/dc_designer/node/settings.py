"""
The designer node's parameters: the schema and the validated settings (no rclpy).

:data:`DESIGNER_PARAMETERS` is the declarative table the node declares (with the common
``executor`` and ``cpu_affinity``); :func:`designer_settings` checks a whole set of values,
including the rules between parameters (the weights' sizes follow the model, the design
settings are a valid :class:`~dc_designer.core.config.DesignConfig`), and returns the
:class:`DesignerSettings` a redesign runs with. Every parameter but the model and
``output_dir`` may change at run time; a set is validated as a whole.
"""

from dataclasses import dataclass, field
import os
from typing import Optional

from dc_common.parameters import (check_values, choice, flag, floats, integer,
                                  limits_parameters, number, operating_point,
                                  operating_point_parameters, ParameterError, text)
from dc_common.validation import check_psd, NamedValueError
from dc_designer.core.acceptance import ACCEPT_MODES, AcceptanceConfig
from dc_designer.core.affine import OFFSET_MODES
from dc_designer.core.config import DesignConfig, VARIANTS, VERTICES
from dc_designer.core.relaxations import relaxation_names
from dc_designer.core.sdp.spec import FORMULATIONS
from dc_designer.recording.provenance import identity, learned_identity, RESUME_MODES
from dc_designer.recording.recorder import DEFAULT_BOUND, DEFAULT_STEP_TOLERANCE
from dc_plant.model.models import make_model, parse_model_params
from dc_plant.model.selection import model_parameters, user_model
import numpy as np

# The linear model's matrices A and B (as LinearModel names them) are these parameters.
LINEAR_PARAMETERS = {'A': 'linear.A', 'B': 'linear.B'}
STATE_EFFORT_MODES = ('applied', 'ignore')
PUBLISH_MODES = ('auto', 'approve')

DESIGNER_PARAMETERS = model_parameters('plant model whose Jacobians are the candidate '
                                       'models') + (
    floats('linear.A', "model 'linear': A, n_x*n_x values row-major", read_only=True),
    floats('linear.B', "model 'linear': B, n_x*n_u values row-major", read_only=True),
    choice('vertices', 'jacobians', "candidate models: 'jacobians' (the model's at the "
           "recorded points) or 'learned' (a model fitted to the recorded transitions; the "
           'model is not used, n_x and n_u come from the data, Q, R, V must be set, W is '
           "the fit's residual covariance)", VERTICES, read_only=True),
    choice('formulation', 'dc', "'lqr' (about the origin), 'robust' or 'dc' "
           '(data-conforming robust LQR)', FORMULATIONS),
    number('gamma', 10.0, 'DC regularisation weight', 'a finite number >= 0', open_low=False),
    floats('Q', 'state cost, n_x*n_x values row-major or n_x diagonal (empty: the model)'),
    floats('R', 'input cost, n_u*n_u values row-major or n_u diagonal (empty: the model)'),
    floats('V', 'exploration covariance, n_u*n_u or n_u diagonal (empty: the model)'),
    floats('W', 'design process noise covariance, n_x*n_x or n_x diagonal (empty: the '
           'model)'),
    choice('variant', 'paper', "'paper' or 'published' (the authors' code)", VARIANTS),
    choice('relax', 'none', "'none' (strict designs only), or the relaxation used when the "
           'strict design has no gain', relaxation_names()),
    integer('window', 0, 'design on the newest window pairs only (0: all)'),
    integer('min_samples', 20, 'fewer recorded pairs than this is bad_input', minimum=1),
    text('output_dir', '', "data set and results directory ('': $ROS_HOME/dc_designer)",
         read_only=True),
    choice('resume', 'auto', "at start-up, restore output_dir's dataset.npz: 'auto' only when "
           'its provenance matches (model and parameters, dimensions, weights), '
           "'always', 'never'; one not restored is set aside, never deleted", RESUME_MODES,
           read_only=True),
    integer('persist_every', 500, 'persist the data set every this many new pairs (0: only at '
            'redesign and shutdown)'),
    flag('export_bag_on_persist', False, 'at every persist, also write the data set and the '
         'published gains as a rosbag2 (MCAP) in output_dir/dataset_bag'),
    number('auto_redesign_period_s', 0.0, 'redesign this long after the previous one ended '
           '(0: off)', 'a finite number >= 0 (0 = off)', open_low=False),
    choice('state_effort', 'applied', "what a /dc/state message's effort is: 'applied' (the "
           "input the plant applied on the step that produced the state, dc_plant's "
           "contract) or 'ignore' (e.g. a robot's measured torques: pairs by arrival)",
           STATE_EFFORT_MODES, read_only=True),
    number('step_tolerance', DEFAULT_STEP_TOLERANCE, 'a state is the successor of the '
           'previous one when their stamp gap is within this fraction of the nominal step',
           'a number in [0, 0.5)', high=0.499999, open_low=False, read_only=True),
    number('state_bound', DEFAULT_BOUND, 'largest credible |x_i| of a /dc/state message; a '
           'larger one is refused', 'a positive finite number'),
    number('input_bound', DEFAULT_BOUND, 'largest credible |u_i| of a /dc/input message (and '
           'of the applied input a state carries); a larger one is refused',
           'a positive finite number'),
    choice('accept', 'none', "'none', or 'simulate': publish a design only through the "
           'trust-region acceptance test on the model', ACCEPT_MODES),
    integer('accept_rollouts', AcceptanceConfig.rollouts, 'rollouts per candidate of the '
            'acceptance test, and of the fresh validation of the accepted gain', minimum=1),
    integer('accept_horizon', AcceptanceConfig.horizon, 'steps per rollout of the acceptance '
            'test', minimum=1),
    number('max_divergence', DesignConfig.max_divergence, 'publish an uncertified gain only '
           'when its validation bounds the divergence probability by at most this (95 % '
           'Clopper-Pearson)', 'a probability in (0, 1)', high=1.0 - 1e-12),
    flag('publish_unproven', False, 'also publish a gain that has neither a certificate nor '
         'a passing validation (last_publish_basis: user_override)'),
    floats('u_min', 'actuator lower limits, n_u values (empty: none): the acceptance test '
           'and its validation clip every rollout input to [u_min, u_max]', finite=False),
    floats('u_max', 'actuator upper limits, n_u values (empty: none)', finite=False),
    choice('publish', 'auto', "'auto': a gain the rule allows goes to /dc/gain at once; "
           "'approve': it is proposed on ~/proposal and published only by a ~/approve call",
           PUBLISH_MODES),
    choice('offset', 'zero', 'zero: the policy u = K x + v; two_stage: after the gain, the '
           'second stage of the Remark of the paper, u_bar (u = K x + u_bar + v), kept only '
           'when paired model rollouts find it cheaper (docs/numerics.md section 14)',
           OFFSET_MODES),
) + operating_point_parameters()
WEIGHTS = (('Q', False), ('R', True), ('V', True), ('W', False))


@dataclass(frozen=True)
class DesignerSettings:
    """
    Validated parameters of the designer (see :func:`designer_settings`).

    ``accept`` is ``(rollouts, horizon)`` with ``accept: simulate``, else ``None``.
    """

    model_name: str
    model: object
    model_params: str
    config: DesignConfig
    window: int
    min_samples: int
    output_dir: str
    persist_every: int
    auto_redesign_period_s: float
    export_bag_on_persist: bool = False
    state_bound: float = DEFAULT_BOUND
    input_bound: float = DEFAULT_BOUND
    accept: Optional[tuple] = None
    publish_unproven: bool = False
    publish: str = 'auto'
    limits: tuple = ((), ())
    resume: str = 'auto'
    state_effort: str = 'applied'
    step_tolerance: float = DEFAULT_STEP_TOLERANCE
    warnings: tuple = field(default_factory=tuple)
    offset: str = 'zero'
    x_eq: np.ndarray = field(default_factory=lambda: np.empty(0))
    u_eq: np.ndarray = field(default_factory=lambda: np.empty(0))

    def operating_point(self, n_x, n_u):
        """Return the checked ``(x_eq, u_eq)`` for data of sizes ``n_x``, ``n_u``."""
        return operating_point(self.x_eq, self.u_eq, n_x, n_u)

    def describe(self):
        """Return the design settings as ``name=value`` text for the start-up log."""
        config = self.config
        items = ['vertices=%s' % config.vertices,
                 'formulation=%s' % config.formulation, 'gamma=%g' % config.gamma,
                 'variant=%s' % config.variant, 'relax=%s' % config.relax,
                 'min_samples=%d' % config.min_samples]
        items.append('accept=%s' % ('none' if self.accept is None else
                                    'simulate (%d rollouts x %d steps)' % self.accept))
        items.append('publish: certified, or validated with divergence <= %g%s'
                     % (config.max_divergence,
                        ', or unproven (publish_unproven)' if self.publish_unproven else ''))
        return ', '.join(items)

    def identity(self):
        """Return what the recorded pairs mean (``recording.provenance.identity``)."""
        if self.model is None:  # learned vertices: no model, the sizes from the data
            return learned_identity(self.config)
        return identity(self.model_name, self.model, self.config.weights(self.model),
                        parse_model_params(self.model_params))

    def configuration(self):
        """Return the other settings, as a provenance record keeps them."""
        config = self.config
        return {'formulation': config.formulation, 'gamma': config.gamma,
                'variant': config.variant, 'relax': config.relax, 'window': self.window,
                'min_samples': self.min_samples,
                'accept': None if self.accept is None else list(self.accept),
                'max_divergence': config.max_divergence,
                'publish_unproven': self.publish_unproven, 'publish': self.publish,
                'u_min': list(self.limits[0]), 'u_max': list(self.limits[1]),
                'resume': self.resume, 'offset': self.offset,
                'x_eq': [float(v) for v in self.x_eq], 'u_eq': [float(v) for v in self.u_eq],
                'state_effort': self.state_effort, 'step_tolerance': self.step_tolerance}


def default_output_dir(env=None):
    """Return ``$ROS_HOME/dc_designer`` (``ROS_HOME`` defaults to ``~/.ros``)."""
    env = os.environ if env is None else env
    ros_home = env.get('ROS_HOME') or os.path.join(os.path.expanduser('~'), '.ros')
    return os.path.join(ros_home, 'dc_designer')


def _model(checked):
    """Return ``(model, warnings)`` of the model parameters."""
    A, B = checked['linear.A'], checked['linear.B']
    model = user_model(checked['model'], checked['model_params'], A, B)
    if model is not None:
        return model, ()
    if checked['model'] != 'linear':
        warnings = (('linear.A and linear.B are ignored for model %r' % checked['model'],)
                    if A.size or B.size else ())
        return make_model(checked['model']), warnings
    for name, array in (('linear.A', A), ('linear.B', B)):
        if array.size == 0:
            raise ParameterError(name, 'model linear needs it (flat row-major)')
    try:
        return make_model('linear', A=A, B=B), ()
    except NamedValueError as error:
        raise ParameterError.of(error, LINEAR_PARAMETERS.get(error.parameter)) from None


def _weights(checked, model):
    """Return ``{name: checked matrix or None}`` of ``Q``, ``R``, ``V``, ``W``."""
    weights = {}
    for name, strict in WEIGHTS:
        size = model.n_x if name in ('Q', 'W') else model.n_u
        if checked[name].size == 0:
            weights[name] = None
            continue
        try:
            weights[name] = check_psd(name, checked[name], size, strict=strict)
        except NamedValueError as error:
            raise ParameterError(name, '%s (flat row-major %d*%d values, or %d diagonal '
                                 'values)' % (error.expectation, size, size, size)) from None
    return weights


def _output_dir(value):
    """Return the absolute ``output_dir``, created and writable."""
    output_dir = os.path.abspath(os.path.expanduser(value or default_output_dir()))
    try:
        os.makedirs(output_dir, exist_ok=True)
    except OSError as error:
        raise ParameterError('output_dir', 'cannot create %s (%s)' % (output_dir, error)) \
            from None
    if not os.access(output_dir, os.W_OK | os.X_OK):
        raise ParameterError('output_dir', 'expected a writable directory but %s is not'
                             % output_dir)
    return output_dir


def _limits(checked, model):
    """Return ``(u_min, u_max)`` as tuples, checked against the model's ``n_u`` if known."""
    u_min, u_max = tuple(checked['u_min'].tolist()), tuple(checked['u_max'].tolist())
    n_u = model.n_u if model is not None else max(len(u_min), len(u_max), 1)
    limits_parameters(u_min, u_max, n_u)
    return u_min, u_max


def designer_settings(values):
    """
    Validate raw parameter values into :class:`DesignerSettings`.

    Parameters
    ----------
    values : dict
        Parameter name to value (missing names take the defaults; matrix parameters are
        flat sequences, empty for the model's default).

    Raises
    ------
    ParameterError
        Naming the first invalid parameter and what was expected.

    """
    checked = check_values(DESIGNER_PARAMETERS, values)
    learned = checked['vertices'] == 'learned'
    # Learned vertices use no model: the weights stay flat until the data fix the sizes.
    model, warnings = (None, ()) if learned else _model(checked)
    if learned:
        weights = {name: (checked[name] if checked[name].size else None)
                   for name, _ in WEIGHTS}
    else:
        weights = _weights(checked, model)
    try:
        config = DesignConfig(formulation=checked['formulation'], gamma=checked['gamma'],
                              variant=checked['variant'], relax=checked['relax'],
                              min_samples=checked['min_samples'],
                              max_divergence=checked['max_divergence'],
                              vertices=checked['vertices'], **weights)
        if not learned:
            config.weights(model)
    except NamedValueError as error:  # the settings' own checks name their parameter
        raise ParameterError.of(error) from None
    accept = None
    if checked['accept'] == 'simulate':
        accept = (checked['accept_rollouts'], checked['accept_horizon'])
        AcceptanceConfig(rollouts=accept[0], horizon=accept[1])
    if model is not None:
        operating_point(checked['x_eq'], checked['u_eq'], model.n_x, model.n_u)
    return DesignerSettings(
        offset=checked['offset'], x_eq=checked['x_eq'], u_eq=checked['u_eq'],
        model_name=checked['model'], model=model, model_params=checked['model_params'],
        config=config, window=checked['window'], min_samples=checked['min_samples'],
        output_dir=_output_dir(checked['output_dir']), persist_every=checked['persist_every'],
        auto_redesign_period_s=checked['auto_redesign_period_s'],
        export_bag_on_persist=checked['export_bag_on_persist'],
        state_bound=checked['state_bound'], input_bound=checked['input_bound'], accept=accept,
        publish_unproven=checked['publish_unproven'], publish=checked['publish'],
        limits=_limits(checked, model), resume=checked['resume'],
        state_effort=checked['state_effort'], step_tolerance=checked['step_tolerance'],
        warnings=warnings)
