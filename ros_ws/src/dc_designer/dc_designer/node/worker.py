"""
The designer's solver process: the redesign step runs here, away from the recording.

One spawned process (:func:`dc_designer.worker_pool.spawn_pool`: it ignores
SIGINT, leaving the stop to the node, and ends with the node) at ``nice`` 10, on the node's
CPUs. A solve then neither holds the recording's GIL nor competes with the loop at normal
priority. :func:`redesign_reply` is what the node submits: the designer's redesign
(:func:`dc_designer.core.redesign.run_redesign`, the one ``iterate`` runs too) with the
node's settings and gain-in-force estimate, answered as the JSON body, the gain and the
offset (:class:`SolverReply`). The JSON is built here, not in the node: the node's service
thread shares the GIL with the recording, which takes it for every message of a full-speed
loop, so every bit of Python work left to that thread lengthens the answer.
"""

from dataclasses import dataclass, replace
import os
from typing import Optional

from dc_common.affinity import pin_process
from dc_designer.core.redesign import designer_acceptance, FittedGain, run_redesign
from dc_designer.worker_pool import spawn_pool
import numpy as np

NICE = 10


@dataclass(frozen=True)
class RedesignRequest:
    """
    Everything one redesign needs, sent to the solver process.

    Attributes
    ----------
    X, U : ndarray
        The recorded pairs, oldest first.
    X_next : ndarray or None
        Their successors (NaN rows: none); the transitions of learned vertices.
    model : PlantModel or None
        The design's model (``None`` with learned vertices).
    config : DesignConfig
        The design settings.
    accept : tuple of (rollouts, horizon) or None
        The acceptance test, or none.
    limits : tuple
        The actuator limits ``(u_min, u_max)`` of every rollout (empty: none).
    pairs_under_gain : int or None
        Pairs recorded since the last published gain (``None``: none was published).
    seed : int
        Seed of the acceptance test and of a ``fixedpoint`` design's rollouts (the node
        passes the redesign's iteration number).
    publish_unproven : bool
        Publish a gain with no certificate and no passing validation too.
    offset : {'zero', 'two_stage'}
        ``'two_stage'``: after a gain to publish, stage two's ``u_bar``
        (:mod:`dc_designer.core.affine`).

    """

    X: np.ndarray
    U: np.ndarray
    X_next: Optional[np.ndarray]
    model: object
    config: object
    accept: Optional[tuple] = None
    limits: tuple = ((), ())
    pairs_under_gain: Optional[int] = None
    seed: int = 0
    publish_unproven: bool = False
    offset: str = 'zero'


@dataclass(frozen=True)
class SolverReply:
    """
    The solver process's answer: ``body`` (the reply's JSON object), ``K`` and ``offset``.

    What travels back to the node of a :class:`~dc_designer.core.redesign.RedesignReply`:
    ``body`` its :meth:`~dc_designer.core.redesign.RedesignReply.to_json_dict`, ``K`` the
    gain to publish (``None``: none; ``body['publish_basis']`` says on what basis, or
    ``'none'``), ``offset`` the affine policy's ``u_bar`` stage two kept (``None``: a linear
    policy; ``body['offset']`` its record).
    """

    body: dict
    K: Optional[np.ndarray] = None
    offset: Optional[np.ndarray] = None


def _init_solver(cpus):
    """Set up the solver process: low priority, the node's CPUs."""
    os.nice(NICE)
    if cpus:
        pin_process(set(cpus))


def _warm_up():
    """Return the pid once the design core is imported (it is, at module level)."""
    return os.getpid()


def start_solver(cpus=None):
    """Return the one-process pool of the solver, already started."""
    return spawn_pool(1, initializer=_init_solver, initargs=(sorted(cpus or ()),),
                      warm_up=_warm_up)


def redesign(request):
    """
    Run the designer's redesign for the node; return its typed reply.

    The reply is a :class:`~dc_designer.core.redesign.RedesignReply`: the node's settings,
    the gain in force fitted to the newest pairs recorded under it
    (:class:`~dc_designer.core.redesign.FittedGain`) for the acceptance test, and the
    redesign's number (``request.seed``) seeding the design's rollouts, the test and stage
    two.
    """
    acceptance = None if request.accept is None else \
        designer_acceptance(*request.accept, limits=request.limits)
    return run_redesign(request.X, request.U, request.model,
                        replace(request.config, seed=int(request.seed)),
                        incumbent=FittedGain(request.pairs_under_gain), acceptance=acceptance,
                        seed=request.seed, X_next=request.X_next,
                        publish_unproven=request.publish_unproven, offset=request.offset,
                        limits=request.limits)


def redesign_reply(request):
    """Run :func:`redesign`; return what travels back to the node, a :class:`SolverReply`."""
    reply = redesign(request)
    return SolverReply(body=reply.to_json_dict(), K=reply.K, offset=reply.u_bar)
