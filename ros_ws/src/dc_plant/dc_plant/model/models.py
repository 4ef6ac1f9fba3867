r"""
Plant models shared by the plant node, the designer and the experiments.

Every model is a discrete-time system

.. math::

    x_{k+1} = f(x_k, u_k) + w_k, \qquad w_k \sim \mathcal N(0, W),

with a vectorised :meth:`PlantModel.step` (leading batch axes are allowed, so a Monte
Carlo run steps all trials at once) and its Jacobians
``A = df/dx``, ``B = df/du`` (:meth:`PlantModel.jacobians`, vectorised the same way).
Models are chosen by name with :func:`make_model`: a built-in name (:data:`MODELS`) or a
user class ``'package.module:ClassName'`` that implements :class:`PlantModel`
(``docs/plant_models.md``), built with the keyword arguments of ``model_params``
(:func:`parse_model_params`) and checked by :func:`check_model`. This module never imports
rclpy.
"""

import importlib

from dc_common.validation import as_matrix, check_psd, NamedValueError
# PlantModel is defined in base (so that the MuJoCo plants, which this registry loads,
# need not import the registry) and is part of this module's interface.
from dc_plant.model.base import PlantModel
import numpy as np
import yaml


class PaperExample(PlantModel):
    r"""
    The nonlinear example of the paper (eq. "example dynamic system").

    .. math::

        x_{k+1} = \begin{bmatrix} .98 & .1 \\ 0 & .95 \end{bmatrix} x_k
                  + \begin{bmatrix} .25 x_{2,k}^2 \\ 0 \end{bmatrix}
                  + \begin{bmatrix} 0 \\ .1 + .25 \tanh x_{1,k} \end{bmatrix} u_k + w_k

    with Jacobians (eq. "samples2vertex")

    .. math::

        A = \begin{bmatrix} .98 & .1 + .5 x_2 \\ .25 (1 - \tanh^2 x_1) u & .95 \end{bmatrix},
        \qquad B = \begin{bmatrix} 0 \\ .1 + .25 \tanh x_1 \end{bmatrix},

    and the paper's weights ``Q = diag(1, .5)``, ``R = 1``, ``V = .05``, ``W = diag(.2, .1)``.
    The input gain ``.1 + .25 tanh x1`` changes sign at ``x1 = atanh(-.4) = -0.42``.
    """

    name = 'paper_example'
    n_x = 2
    n_u = 1
    A_lin = np.array([[0.98, 0.1], [0.0, 0.95]])

    def __init__(self):
        self.Q = np.diag([1.0, 0.5])
        self.R = np.array([[1.0]])
        self.V = np.array([[0.05]])
        self.W = np.diag([0.2, 0.1])

    def drift(self, x, u):
        """Noise-free paper dynamics, vectorised over leading axes."""
        x1, x2 = x[..., 0], x[..., 1]
        u1 = u[..., 0]
        next1 = 0.98 * x1 + 0.1 * x2 + 0.25 * x2 ** 2
        next2 = 0.95 * x2 + (0.1 + 0.25 * np.tanh(x1)) * u1
        return np.stack([next1, next2], axis=-1)

    @staticmethod
    def scheduling_parameters(x):
        """
        Return the state-dependent entries ``(A(1,2), B(2,1))`` of the Jacobians at ``x``.

        ``A(1,2) = .1 + .5 x2`` and ``B(2,1) = .1 + .25 tanh x1``: the axes of the paper's
        Figure 1 (``x`` is ``(..., 2)``; non-finite states give non-finite entries).
        """
        x = np.asarray(x, dtype=float)
        with np.errstate(all='ignore'):
            return 0.1 + 0.5 * x[..., 1], 0.1 + 0.25 * np.tanh(x[..., 0])

    def jacobians(self, x, u):
        """Analytic Jacobians of the paper's example at ``(x, u)``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        x1 = x[..., 0]
        u1 = u[..., 0]
        batch = np.broadcast_shapes(x1.shape, u1.shape)
        a12, b21 = self.scheduling_parameters(x)
        A = np.empty(batch + (2, 2))
        A[..., 0, 0] = 0.98
        A[..., 0, 1] = a12
        A[..., 1, 0] = 0.25 * (1.0 - np.tanh(x1) ** 2) * u1
        A[..., 1, 1] = 0.95
        B = np.zeros(batch + (2, 1))
        B[..., 1, 0] = b21
        return A, B


class PaperActuator(PlantModel):
    r"""
    The paper's example driven through a second-order actuator: 4 states, 1 input.

    .. math::

        x_{1,k+1} &= .98 x_{1,k} + .1 x_{2,k} + .25 x_{2,k}^2 \\
        x_{2,k+1} &= .95 x_{2,k} + (.1 + .25 \tanh x_{1,k}) x_{3,k} \\
        x_{3,k+1} &= a x_{3,k} + (1 - a) x_{4,k} \\
        x_{4,k+1} &= a x_{4,k} + (1 - a) u_k, \qquad (+ w_k)

    The paper's plant (:class:`PaperExample`), whose input is now the output ``x3`` of two
    first-order lags of unit DC gain, each the exact (zero-order-hold) discretisation at
    ``dt = .1 s`` of a lag of time constant ``tau = .1 / ln 2 = .144 s``: ``a = .5``. The
    input gain ``.1 + .25 tanh x1`` still changes sign at ``x1 = -0.42``, and the lags make
    the plant react late, so a gain designed at the origin fails where the data are not:
    the Riccati gain of the linearisation at the origin is stable in none of the
    yardstick's 1000 trials, while ``K0 = 0`` is stable in all of them (a safe gain to
    collect data with; ``docs/results/second_plant.md``).

    Jacobians: ``A(1,2) = .1 + .5 x2``, ``A(2,1) = .25 (1 - tanh^2 x1) x3``,
    ``A(2,3) = .1 + .25 tanh x1``; every other entry constant, ``B = (0, 0, 0, 1 - a)'``.
    Weights: ``Q = diag(1, .5, 0, 0)`` (the paper's, on the paper's states), ``R = 1``,
    ``V = .05``, ``W = diag(.1, .05, .005, .005)``.
    """

    name = 'paper_actuator'
    n_x = 4
    n_u = 1
    lag = 0.5

    def __init__(self):
        self.Q = np.diag([1.0, 0.5, 0.0, 0.0])
        self.R = np.array([[1.0]])
        self.V = np.array([[0.05]])
        self.W = np.diag([0.1, 0.05, 0.005, 0.005])

    def drift(self, x, u):
        """Noise-free dynamics, vectorised over leading axes."""
        x1, x2, x3, x4 = x[..., 0], x[..., 1], x[..., 2], x[..., 3]
        a = self.lag
        return np.stack([0.98 * x1 + 0.1 * x2 + 0.25 * x2 ** 2,
                         0.95 * x2 + (0.1 + 0.25 * np.tanh(x1)) * x3,
                         a * x3 + (1.0 - a) * x4,
                         a * x4 + (1.0 - a) * u[..., 0]], axis=-1)

    def jacobians(self, x, u):
        """Analytic Jacobians at ``(x, u)``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        x1, x2, x3 = x[..., 0], x[..., 1], x[..., 2]
        batch = np.broadcast_shapes(x1.shape, u[..., 0].shape)
        a = self.lag
        A = np.zeros(batch + (4, 4))
        A[..., 0, 0] = 0.98
        A[..., 0, 1] = 0.1 + 0.5 * x2
        A[..., 1, 0] = 0.25 * (1.0 - np.tanh(x1) ** 2) * x3
        A[..., 1, 1] = 0.95
        A[..., 1, 2] = 0.1 + 0.25 * np.tanh(x1)
        A[..., 2, 2] = a
        A[..., 2, 3] = 1.0 - a
        A[..., 3, 3] = a
        B = np.zeros(batch + (4, 1))
        B[..., 3, 0] = 1.0 - a
        return A, B


class LinearModel(PlantModel):
    """
    Linear plant ``x+ = A x + B u + w``.

    Parameters
    ----------
    A : array_like, shape (n_x, n_x)
    B : array_like, shape (n_x, n_u)
    W : array_like, shape (n_x, n_x), optional
        Process noise covariance, default ``0.01 I``.
    Q, R, V : array_like, optional
        Default design weights, default ``I``, ``I`` and ``0.05 I``.

    """

    name = 'linear'

    def __init__(self, A, B, W=None, Q=None, R=None, V=None):
        self.A = as_matrix('A', A)
        self.n_x = self.A.shape[0]
        if self.A.shape != (self.n_x, self.n_x):
            raise NamedValueError('A', 'expected a square matrix but found shape %s'
                                  % (self.A.shape,))
        self.B = as_matrix('B', B, rows=self.n_x)
        self.n_u = self.B.shape[1]
        self.W = check_psd('W', 0.01 * np.eye(self.n_x) if W is None else W, self.n_x)
        self.Q = check_psd('Q', np.eye(self.n_x) if Q is None else Q, self.n_x)
        self.R = check_psd('R', np.eye(self.n_u) if R is None else R, self.n_u, strict=True)
        self.V = check_psd('V', 0.05 * np.eye(self.n_u) if V is None else V, self.n_u,
                           strict=True)

    def drift(self, x, u):
        """Return ``A x + B u`` over leading axes."""
        return x @ self.A.T + u @ self.B.T

    def jacobians(self, x, u):
        """Return the constant ``(A, B)`` broadcast to the batch shape of ``x`` and ``u``."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        return (np.broadcast_to(self.A, batch + self.A.shape).copy(),
                np.broadcast_to(self.B, batch + self.B.shape).copy())

    def params(self):
        """Keyword arguments that rebuild this model."""
        return {'A': self.A.copy(), 'B': self.B.copy(), 'W': self.W.copy(),
                'Q': self.Q.copy(), 'R': self.R.copy(), 'V': self.V.copy()}


def _mujoco_builtin(name):
    """Return a builder of the built-in MuJoCo plant ``name``, importing MuJoCo when called."""
    def build():
        # Loaded on use: mujoco takes a third of a second to import, which the models that
        # do not use it should not pay.
        return importlib.import_module('dc_plant.model.mujoco_plant').builtin_plant(name)
    build.__name__ = build.__qualname__ = name
    return build


# MJCF models in dc_plant/model/mjcf/ (dc_plant.model.mujoco_plant.BUILTIN_MODELS).
MUJOCO_MODELS = ('mujoco_arm2', 'mujoco_cartpole', 'mujoco_double_pendulum')
MODELS = {'paper_example': PaperExample, 'paper_actuator': PaperActuator, 'linear': LinearModel,
          **{name: _mujoco_builtin(name) for name in MUJOCO_MODELS}}
MODEL_NAMES_TEXT = "one of %s, or a class 'package.module:ClassName'" % ', '.join(
    repr(name) for name in sorted(MODELS))


def is_user_model(name):
    """Tell whether ``name`` names a user class (``'package.module:ClassName'``)."""
    return isinstance(name, str) and ':' in name


def check_model_name(name):
    """Return ``name`` if it is a built-in name or has the form of a class; else raise."""
    if not isinstance(name, str):
        raise ValueError('expected %s but found %r' % (MODEL_NAMES_TEXT, name))
    if name in MODELS:
        return name
    module, _, attribute = name.partition(':')
    parts = module.split('.') + [attribute]
    if not is_user_model(name) or not all(part.isidentifier() for part in parts):
        raise ValueError('expected %s but found %r' % (MODEL_NAMES_TEXT, name))
    return name


def load_model_class(name):
    """
    Import the class of ``'package.module:ClassName'`` and check it is a :class:`PlantModel`.

    Raises
    ------
    ValueError
        A malformed name, a module that cannot be imported, no such attribute, or not a
        :class:`PlantModel` subclass.

    """
    check_model_name(name)
    module_name, _, class_name = name.partition(':')
    try:
        module = importlib.import_module(module_name)
    except ImportError as error:
        raise ValueError('model %r: cannot import module %r (%s)'
                         % (name, module_name, error)) from None
    cls = getattr(module, class_name, None)
    if cls is None:
        raise ValueError('model %r: module %r has no attribute %r'
                         % (name, module_name, class_name))
    if not isinstance(cls, type) or not issubclass(cls, PlantModel):
        raise ValueError('model %r: expected a subclass of dc_plant.model.models.PlantModel '
                         'but found %r' % (name, cls))
    return cls


def parse_model_params(text):
    """
    Return the constructor arguments of ``model_params``: a YAML mapping as a string.

    An empty string is no arguments. Raises ``ValueError`` for text that is not a mapping
    with string keys.
    """
    if text is None or not str(text).strip():
        return {}
    try:
        value = yaml.safe_load(str(text))
    except yaml.YAMLError as error:
        raise ValueError('model_params: expected a YAML mapping but the text does not parse '
                         '(%s)' % str(error).replace('\n', ' ')) from None
    if value is None:
        return {}
    if not isinstance(value, dict) or not all(isinstance(key, str) for key in value):
        raise ValueError('model_params: expected a YAML mapping of argument names to values '
                         'but found %r' % (value,))
    return value


def check_model(model, name=None):
    """
    Return ``model`` after checking it keeps the :class:`PlantModel` contract.

    Sizes ``n_x, n_u >= 1``; weights ``Q >= 0``, ``R > 0``, ``V > 0``, ``W >= 0`` of the
    right sizes; at ``x = 0, u = 0`` (single and batched) finite successors and Jacobians of
    the shapes the interface states.

    Raises
    ------
    ValueError
        Naming the model and what broke the contract.

    """
    label = 'model %r' % (name or getattr(model, 'name', type(model).__name__))
    sizes = []
    for attribute in ('n_x', 'n_u'):
        value = getattr(model, attribute, None)
        if isinstance(value, bool) or not isinstance(value, (int, np.integer)) or value < 1:
            raise ValueError('%s: %s: expected an integer >= 1 but found %r'
                             % (label, attribute, value))
        sizes.append(int(value))
    n_x, n_u = sizes
    try:
        for attribute, size, strict in (('Q', n_x, False), ('R', n_u, True),
                                        ('V', n_u, True), ('W', n_x, False)):
            check_psd(attribute, getattr(model, attribute, None), size, strict=strict)
    except (ValueError, TypeError) as error:
        raise ValueError('%s: %s' % (label, error)) from None
    for batch in ((), (3,)):
        x, u = np.zeros(batch + (n_x,)), np.zeros(batch + (n_u,))
        try:
            x_next = np.asarray(model.drift(x, u), dtype=float)
            A, B = (np.asarray(J, dtype=float) for J in model.jacobians(x, u))
        except Exception as error:  # the user's code: report whatever it raised
            raise ValueError('%s: drift or jacobians at x = 0, u = 0 (batch %s) raised %s: %s'
                             % (label, batch, type(error).__name__, error)) from None
        for what, array, shape in (('drift', x_next, batch + (n_x,)),
                                   ('jacobians A', A, batch + (n_x, n_x)),
                                   ('jacobians B', B, batch + (n_x, n_u))):
            if array.shape != shape:
                raise ValueError('%s: %s at x = 0, u = 0: expected shape %s but found %s'
                                 % (label, what, shape, array.shape))
            if not np.all(np.isfinite(array)):
                raise ValueError('%s: %s at x = 0, u = 0: expected finite values'
                                 % (label, what))
    return model


def make_model(name, **params):
    """
    Build a model by registry name.

    Parameters
    ----------
    name : str
        ``'paper_example'``, ``'paper_actuator'``, ``'linear'``, a MuJoCo model
        (``'mujoco_cartpole'``, ``'mujoco_double_pendulum'``, ``'mujoco_arm2'``;
        :mod:`dc_plant.model.mujoco_plant`) or a user class ``'package.module:ClassName'``.
    **params
        Model arguments; ``linear`` needs ``A`` and ``B`` (``W``, ``Q``, ``R``, ``V``
        optional). Flat row-major arrays are accepted for ``A`` and ``B`` when the other
        fixes the sizes (``B`` flat is taken as one column per input of ``n_x`` rows). A
        user class gets them as its constructor's keyword arguments.

    Raises
    ------
    ValueError
        Unknown name, a user class that does not load, construct or keep the contract
        (:func:`check_model`), or arguments of the wrong shape.

    """
    if is_user_model(name):
        cls = load_model_class(name)
        try:
            model = cls(**params)
        except Exception as error:  # the user's constructor: report whatever it raised
            raise ValueError('model %r: constructing it with model_params %r raised %s: %s'
                             % (name, params, type(error).__name__, error)) from None
        return check_model(model, name)
    if name not in MODELS:
        raise ValueError('model: expected %s but found %r' % (MODEL_NAMES_TEXT, name))
    if name != 'linear':
        if params:
            raise ValueError('model %s takes no parameters, found %s' % (name, sorted(params)))
        return MODELS[name]()
    if 'A' not in params or 'B' not in params:
        raise ValueError('model linear: expected parameters A and B')
    A = np.asarray(params.pop('A'), dtype=float)
    if A.ndim == 1:
        n_x = int(round(np.sqrt(A.size)))
        if n_x * n_x != A.size or n_x == 0:
            raise NamedValueError('linear.A', 'expected n_x*n_x values (row-major) but found '
                                  '%d' % A.size)
        A = A.reshape(n_x, n_x)
    B = np.asarray(params.pop('B'), dtype=float)
    if B.ndim == 1:
        if B.size == 0 or B.size % A.shape[0]:
            raise NamedValueError('linear.B', 'expected n_x*n_u values (row-major, n_x=%d) '
                                  'but found %d' % (A.shape[0], B.size))
        B = B.reshape(A.shape[0], -1)
    return LinearModel(A, B, **params)
