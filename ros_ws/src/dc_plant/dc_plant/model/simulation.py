"""
Vectorised closed-loop simulation for Monte Carlo experiments (no rclpy).

Runs ``T`` independent trials of ``x_{k+1} = f(x_k, u_k) + w_k`` with
``u_k = K x_k + u_bar + v_k`` at once (``u_bar = 0``: a linear policy), each trial with its
own gain if wanted.
"""

from dataclasses import dataclass

from dc_common.failure import as_failure_set, DEFAULT_DIVERGENCE_BOUND
from dc_common.validation import psd_factor
import numpy as np


@dataclass
class ClosedLoopRun:
    """
    Trajectories and verdicts of a batch of closed-loop trials.

    Attributes
    ----------
    X : ndarray, shape (T, steps + 1, n_x)
        States ``x_0 .. x_steps``; NaN after a trial diverged (its state is frozen).
    U : ndarray, shape (T, steps, n_u)
        Inputs ``u_0 .. u_{steps-1}``.
    stable : ndarray of bool, shape (T,)
        No state of the trial failed (:class:`dc_common.failure.FailureSet`: every state
        finite, ``max_k |x_k|_inf < bound`` and every state within its limit).
    cost : ndarray, shape (T,)
        Mean over the steps of ``x_k' Q x_k + u_k' R u_k`` (k = 0..steps-1); ``inf`` when
        the trial is not stable.
    saturated : ndarray, shape (T,)
        Fraction of the trial's steps (while stable) on which an input was clipped to the
        actuator limits; 0 without limits.

    """

    X: np.ndarray
    U: np.ndarray
    stable: np.ndarray
    cost: np.ndarray
    saturated: np.ndarray = None


def simulate_closed_loop(model, K, steps, rng, x0=None, trials=1, V=None, W=None, Q=None,
                         R=None, bound=DEFAULT_DIVERGENCE_BOUND, limits=None, offset=None):
    """
    Simulate ``trials`` closed loops of ``model`` under ``u = K x + u_bar + v``.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        The plant.
    K : array_like, shape (n_u, n_x) or (trials, n_u, n_x)
        One gain for all trials, or one per trial.
    steps : int
        Number of steps.
    rng : numpy.random.Generator
        Source of the process noise ``w ~ N(0, W)`` and exploration noise ``v ~ N(0, V)``.
    x0 : array_like, shape (n_x,) or (trials, n_x), optional
        Initial state of every trial, or one per trial; default zero.
    trials : int
        Number of independent trials.
    V, W, Q, R : array_like, optional
        Default to the model's.
    bound : float or dc_common.failure.FailureSet
        A trial whose state fails is unstable, and frozen from then on so that no overflow
        propagates. A number is the divergence bound, with the model's own
        ``state_limits`` (a MuJoCo model's pole angle, say): the state fails when it is
        non-finite, ``|x|_inf`` reaches ``bound``, or ``|x_i|`` passes its limit.
    limits : tuple of ndarray, optional
        Actuator limits ``(low, high)``, each ``(n_u,)``
        (:func:`dc_common.validation.input_limits`): the applied input is
        ``clip(K x + u_bar + v, low, high)``, and ``U`` and the cost hold the applied input.
    offset : array_like, shape (n_u,) or (trials, n_u), optional
        The policy's constant input ``u_bar`` (an affine policy); default zero.

    """
    n_x, n_u = model.n_x, model.n_u
    failure = as_failure_set(model, bound)
    K = np.asarray(K, dtype=float)
    if K.shape == (n_u, n_x):
        K = np.broadcast_to(K, (trials, n_u, n_x))
    if K.shape != (trials, n_u, n_x):
        raise ValueError('K: expected shape (%d, %d) or (%d, %d, %d) but found %s'
                         % (n_u, n_x, trials, n_u, n_x, K.shape))
    if offset is None:
        offset = np.zeros((trials, n_u))
    else:
        offset = np.asarray(offset, dtype=float)
        if offset.shape not in ((n_u,), (trials, n_u)):
            raise ValueError('offset: expected shape (%d,) or (%d, %d) but found %s'
                             % (n_u, trials, n_u, offset.shape))
        offset = np.broadcast_to(offset, (trials, n_u))
    V = model.V if V is None else np.asarray(V, dtype=float)
    W = model.W if W is None else np.asarray(W, dtype=float)
    Q = model.Q if Q is None else np.asarray(Q, dtype=float)
    R = model.R if R is None else np.asarray(R, dtype=float)
    chol_w = psd_factor(W)
    chol_v = psd_factor(V)
    X = np.full((trials, steps + 1, n_x), np.nan)
    U = np.full((trials, steps, n_u), np.nan)
    if x0 is None:
        x = np.zeros((trials, n_x))
    else:
        x0 = np.asarray(x0, dtype=float)
        if x0.shape not in ((n_x,), (trials, n_x)):
            raise ValueError('x0: expected shape (%d,) or (%d, %d) but found %s'
                             % (n_x, trials, n_x, x0.shape))
        x = np.broadcast_to(x0, (trials, n_x)).copy()
    X[:, 0] = x
    alive = ~failure.failed(x)
    clipped = np.zeros(trials)
    alive_steps = np.zeros(trials)
    for k in range(steps):
        v = rng.standard_normal((trials, n_u)) @ chol_v.T
        w = rng.standard_normal((trials, n_x)) @ chol_w.T
        u = np.einsum('tij,tj->ti', K, x) + offset + v
        if limits is not None:
            applied = np.clip(u, limits[0], limits[1])
            clipped += alive & np.any(applied != u, axis=1)
            alive_steps += alive
            u = applied
        with np.errstate(over='ignore', invalid='ignore'):
            x_next = model.step(x, u, w)
        U[alive, k] = u[alive]
        alive &= ~failure.failed(x_next)
        x = np.where(alive[:, None], x_next, 0.0)
        X[alive, k + 1] = x[alive]
    stage = np.einsum('tki,ij,tkj->tk', X[:, :-1], Q, X[:, :-1]) + \
        np.einsum('tki,ij,tkj->tk', U, R, U)
    cost = np.where(alive, np.mean(stage, axis=1) if steps else 0.0, np.inf)
    saturated = np.divide(clipped, alive_steps, out=np.zeros(trials), where=alive_steps > 0)
    return ClosedLoopRun(X=X, U=U, stable=alive, cost=cost, saturated=saturated)
