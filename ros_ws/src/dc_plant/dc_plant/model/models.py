r"""
Plant models shared by the plant node, the designer and the experiments.

Every model is a discrete-time system

.. math::

    x_{k+1} = f(x_k, u_k) + w_k, \qquad w_k \sim \mathcal N(0, W),

with a vectorised :meth:`PlantModel.step` (leading batch axes are allowed, so a Monte
Carlo run steps all trials at once) and its Jacobians
``A = df/dx``, ``B = df/du`` (:meth:`PlantModel.jacobians`, vectorised the same way).
Models are chosen by name with :func:`make_model`; this module never imports rclpy.
"""

from dc_common.validation import as_matrix, check_psd
import numpy as np


class PlantModel:
    """
    Interface of a plant model: sizes, dynamics, Jacobians and default weights.

    Attributes
    ----------
    name : str
        Registry name (``make_model(name)`` rebuilds it).
    n_x, n_u : int
        State and input dimensions.
    Q, R, V, W : ndarray
        Default design weights: state cost ``Q >= 0``, input cost ``R > 0``, exploration
        noise covariance ``V > 0`` (``u = K x + v``, ``v ~ N(0, V)``) and process noise
        covariance ``W >= 0``.

    """

    name = 'abstract'
    n_x = 0
    n_u = 0

    def drift(self, x, u):
        """Noise-free map ``f(x, u)``; ``x`` is ``(..., n_x)``, ``u`` is ``(..., n_u)``."""
        raise NotImplementedError

    def jacobians(self, x, u):
        """Return ``(A, B)`` with shapes ``(..., n_x, n_x)`` and ``(..., n_x, n_u)``."""
        raise NotImplementedError

    def step(self, x, u, w=None):
        """Advance one step: ``f(x, u) + w`` (``w`` omitted means no process noise)."""
        x_next = self.drift(np.asarray(x, dtype=float), np.asarray(u, dtype=float))
        if w is not None:
            x_next = x_next + np.asarray(w, dtype=float)
        return x_next

    def defaults(self):
        """Return the default weights as a dict with keys ``Q``, ``R``, ``V``, ``W``."""
        return {'Q': self.Q.copy(), 'R': self.R.copy(), 'V': self.V.copy(), 'W': self.W.copy()}

    def params(self):
        """Return the keyword arguments that rebuild this model with :func:`make_model`."""
        return {}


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
            raise ValueError('A: expected a square matrix but found shape %s' % (self.A.shape,))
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


MODELS = {'paper_example': PaperExample, 'linear': LinearModel}


def make_model(name, **params):
    """
    Build a model by registry name.

    Parameters
    ----------
    name : str
        ``'paper_example'`` or ``'linear'``.
    **params
        Model arguments; ``linear`` needs ``A`` and ``B`` (``W``, ``Q``, ``R``, ``V``
        optional). Flat row-major arrays are accepted for ``A`` and ``B`` when the other
        fixes the sizes (``B`` flat is taken as one column per input of ``n_x`` rows).

    Raises
    ------
    ValueError
        Unknown name, or arguments of the wrong shape.

    """
    if name not in MODELS:
        raise ValueError('model: expected one of %s but found %r' % (sorted(MODELS), name))
    if name == 'paper_example':
        if params:
            raise ValueError('model paper_example takes no parameters, found %s'
                             % sorted(params))
        return PaperExample()
    if 'A' not in params or 'B' not in params:
        raise ValueError('model linear: expected parameters A and B')
    A = np.asarray(params.pop('A'), dtype=float)
    if A.ndim == 1:
        n_x = int(round(np.sqrt(A.size)))
        if n_x * n_x != A.size or n_x == 0:
            raise ValueError('linear.A: expected n_x*n_x values (row-major) but found %d'
                             % A.size)
        A = A.reshape(n_x, n_x)
    B = np.asarray(params.pop('B'), dtype=float)
    if B.ndim == 1:
        if B.size == 0 or B.size % A.shape[0]:
            raise ValueError('linear.B: expected n_x*n_u values (row-major, n_x=%d) but '
                             'found %d' % (A.shape[0], B.size))
        B = B.reshape(A.shape[0], -1)
    return LinearModel(A, B, **params)
