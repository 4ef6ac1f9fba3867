"""
The paper's Monte Carlo protocol (section "Numerical simulations"), without rclpy.

One trial: sample ``GRID_POINTS`` grid points ``x ~ N(0, .5 I)``, ``u ~ N(0, .5)``
independently; take the Jacobians at them as candidate models (``model_vertices``) and their
hull; design the robust and the data-conforming (DC) gains; simulate every gain once on the
true nonlinear plant (``STEPS`` steps from ``x0 = 0`` with the model's ``W`` and ``V``
noise); a closed loop is stable when no state fails: every state finite, ``max |x_k|_inf <
BOUND`` and within the model's ``state_limits`` (:mod:`dc_common.failure`).
The LQR gain about the origin is designed once per run.

Randomness: trial ``i`` of a run with seed ``s`` draws its grid from
``SeedSequence(s, spawn_key=(i, 0))`` and its noise from ``SeedSequence(s, spawn_key=(i, 1))``,
so a trial's result depends on ``(s, i)`` only, not on how trials are split among processes.
Every controller of a trial sees the same noise sequence (common random numbers: the
comparison between controllers is paired). The simulation itself is
:func:`dc_plant.model.simulation.simulate_closed_loop`, run once per trial for all its
controllers.

Modes. ``strict``: :class:`~dc_designer.core.config.DesignConfig` ``variant='paper'``,
``relax='none'``; a trial without a certified gain counts as *no design* (never stable).
``soft``, ``scenario``, ``trim``, ``fixedpoint``: the same with ``relax=<mode>``: every
returned gain (``has_gain``, certified or not) is simulated, and the summaries tabulate the
trials by the gain's ``basis`` (``certificate``, ``validation``, ``none``); ``fixedpoint``
simulates the model while it designs, seeded by its own stream, apart from the evaluation
noise.
``published``: the authors' notebook, with its six departures from the paper each switchable
(:data:`DEPARTURES`; ``docs/numerics.md`` describes them):

``w_zero``
    ``W = 0`` in every design SDP (the simulation keeps ``W``).
``z1_published``
    Their ``Z1`` block ``[Sigma_data; L]`` and ``Upsilon = blkdiag(V, 0)``.
``first_hull_dc``
    The DC gain of every trial is designed on the hull of the *first* trial's sample, with
    the trial's own moments ``Gamma_data`` (their notebook's 1000-trial loop passes the
    first sample's ``ABs_hull`` and each trial's ``X_grid, U_grid``), while the robust gain
    is designed in each trial on all its Jacobians (no hull). Off: both on each trial's
    hull, as in the paper.
``normalise_n``
    ``Sigma_data``, ``Gamma_data`` divided by ``N`` instead of ``N + 1``.
``read_iterate``
    The gain is ``K = L Sigma^-1`` of the solver's variables whatever its termination
    status: for a problem the solver did not solve, the last iterate Clarabel reports
    (``SdpSolution.iterate`` of the Clarabel backend). The published mode therefore builds
    its :class:`~dc_designer.core.sdp.spec.SdpSpec` itself (weights from
    :meth:`DesignConfig.weights`, moments from :func:`data_statistics`, as
    :func:`~dc_designer.core.design.design_from_vertices` does) and calls
    ``solve_spec(spec, backend='clarabel')``.
    No published gain is certified. Off: a gain only when the solver reports ``optimal``.
``nan_stable``
    Their test ``any(abs.(X) .>= 100)`` is false for NaN states, so a run whose states
    become NaN before any finite state reaches 100 counts as stable.

Their margins ``Sigma >= 1e-5 I`` (LQR, robust) and ``1e-6 I`` (DC) come with
``variant='published'``. So are their problem statement and solver defaults
(:data:`PUBLISHED_PATH`, each part switchable for the sensitivity table), though not their
modelling layer (JuMP and Clarabel.jl, docs/numerics.md §11): the vertex LMI as the 2x2
block their code and the paper write (``assembly='reduced'``; ``'3x3'`` is the literal
block with the ``B V^1/2`` row), the cost unscaled and one solve (``scale_cost=False``),
and Clarabel's default
settings (:func:`published_solver_options`: the gap, feasibility and infeasibility
tolerances ``1e-8``, 200 iterations, equilibration, presolve and chordal decomposition on;
the same defaults in Clarabel.jl and the Python package); the project tightens the gap and
feasibility tolerances to ``1e-9`` elsewhere.
"""

from dataclasses import dataclass, field
import time
from typing import Optional

from dc_common.failure import FailureSet
from dc_common.validation import psd_factor
from dc_designer.core.design import (DesignConfig, hull_of_models, learned_model_for,
                                     model_vertices)
from dc_designer.core.identification import certainty_equivalence_gain
from dc_designer.core.moments import data_statistics
from dc_designer.core.redesign import run_redesign
from dc_designer.core.relaxations import available_relaxations
from dc_designer.core.results import NUMERICAL_ERROR
from dc_designer.core.sdp import load_backend, solve_spec
from dc_designer.core.sdp.spec import SdpSpec
from dc_designer.experiments.parallel import report_progress
from dc_plant.model.models import make_model
from dc_plant.model.simulation import simulate_closed_loop
import numpy as np

# The strict design, the authors' statement, then one mode per relaxation (the registry's).
MODES = ('strict', 'published') + available_relaxations()
CONTROLLERS = ('lqr', 'robust', 'dc')
DEPARTURES = ('w_zero', 'z1_published', 'first_hull_dc', 'normalise_n', 'read_iterate',
              'nan_stable')
# Table 1 of the paper: percentages of stable simulations out of 1000.
PAPER_TABLE1 = {'lqr': 0.0, 'robust': 64.9, 'dc': 94.8}
PAPER_TRIALS = 1000
SWEEP_GAMMAS = (0.0, 0.1, 1.0, 10.0, 100.0)
MODEL_NAME = 'paper_example'
GRID_POINTS = 500
GRID_VARIANCE = 0.5
STEPS = 500
BOUND = 100.0
# The authors' problem statement and solver defaults: the 2x2 vertex LMI, Clarabel's defaults
# (chordal decomposition on, tolerances 1e-8); 'lmi' '3x3' is the literal block. Not their
# solver path: they solve through JuMP and Clarabel.jl (docs/numerics.md §11 lists what differs).
PUBLISHED_PATH = {'lmi': '2x2', 'chordal': True, 'tol': 1e-8}
LMI_ASSEMBLIES = {'2x2': 'reduced', '3x3': 'literal'}
VERTICES = ('jacobians', 'learned')
_GRID_STREAM, _NOISE_STREAM, _DESIGN_STREAM, _TRANSITION_STREAM = 0, 1, 2, 3


def default_departures(mode):
    """Return the departures in force by default: all on in ``published``, else all off."""
    return {name: mode == 'published' for name in DEPARTURES}


@dataclass
class GainDesign:
    """
    One designed gain as the protocol uses it.

    Attributes
    ----------
    status : str
        Design status in the project's vocabulary (``optimal``, ``infeasible``, ...).
    K : ndarray or None
        The gain simulated, ``None`` for *no design*.
    certified : bool
        Certified (never in the published mode).
    full_hull : bool
        Certified at every recorded point (hence on their hull).
    source : str
        ``'solution'``, ``'iterate'`` (published ``read_iterate`` on an unsolved problem)
        or ``'none'``.
    basis : str
        What stands behind the gain (:data:`dc_designer.core.evidence.BASES`).

    """

    status: str
    K: Optional[np.ndarray] = None
    certified: bool = False
    full_hull: bool = False
    source: str = 'none'
    basis: str = 'none'

    @property
    def designed(self):
        """Return whether there is a gain to simulate."""
        return self.K is not None


@dataclass
class Protocol:
    """
    Everything a worker needs to run trials; built once by :func:`prepare_protocol`.

    Attributes
    ----------
    mode : str
        One of :data:`MODES`.
    seed : int
        Root of every trial's randomness.
    gammas : tuple of float
        DC weights designed in every trial.
    departures : dict
        ``{name: bool}`` over :data:`DEPARTURES`.
    lqr : GainDesign
        LQR about the origin (once per run).
    first_hull : tuple or None
        ``(A, B)`` of the hull vertices of the first trial's sample, on which every trial's
        DC gain is designed (``first_hull_dc``); ``None`` otherwise.
    path : dict
        The published mode's solver path (:data:`PUBLISHED_PATH`).
    record_trial : int
        Trial whose grid and trajectories are kept (Figure 1).
    vertices : str
        ``'jacobians'``: the plant's Jacobians at the grid are the candidate models;
        ``'learned'``: each trial fits a model to its grid's transitions
        (:func:`sample_transitions`) and designs on it, using no equation of the plant.
    model_name, model_params : str, dict
        The plant (``make_model`` arguments); the published mode runs the paper's only.

    """

    mode: str
    seed: int
    gammas: tuple
    departures: dict
    lqr: GainDesign
    first_hull: Optional[tuple] = None
    path: dict = field(default_factory=lambda: dict(PUBLISHED_PATH))
    record_trial: int = 0
    vertices: str = 'jacobians'
    model_name: str = MODEL_NAME
    model_params: dict = field(default_factory=dict)
    lqr_design_s: float = field(default=float('nan'), compare=False)

    def model(self):
        """Build the plant model of the run."""
        return make_model(self.model_name, **self.model_params)

    @property
    def published(self):
        """Return whether the mode is the authors' notebook (``'published'``)."""
        return self.mode == 'published'


@dataclass
class ControllerOutcome:
    """
    One controller in one trial.

    ``cost`` is the trial's mean ``x'Qx + u'Ru`` when the run stayed finite and bounded,
    else NaN; ``nan_only`` marks a run counted stable only by the ``nan_stable`` rule.
    ``K`` is the gain simulated (rows of floats, ``None`` without a gain); ``design_s`` the
    wall time of its design (the LQR gain's once per run), not compared between outcomes.
    """

    status: str
    designed: bool
    stable: bool
    cost: float
    certified: bool = False
    full_hull: bool = False
    nan_only: bool = False
    basis: str = 'none'
    K: Optional[tuple] = None
    design_s: float = field(default=float('nan'), compare=False)


@dataclass
class TrialOutcome:
    """
    The outcome of one trial: per controller, and the trajectories of the recorded trial.

    ``dc`` maps each gamma to its outcome; ``ce`` is the certainty-equivalence baseline
    (outside the published mode). ``grid`` is ``(X, U)`` of the sample and
    ``trajectories`` maps ``'lqr'``, ``'robust'`` and ``('dc', gamma)`` to ``(X, U)`` of
    the closed loop (``None`` without a gain); both only for the recorded trial.
    ``simulate_s`` is the wall time of the trial's one batched simulation (not compared).
    """

    index: int
    lqr: ControllerOutcome
    robust: ControllerOutcome
    dc: dict
    ce: Optional[ControllerOutcome] = None
    grid: Optional[tuple] = None
    trajectories: Optional[dict] = None
    simulate_s: float = field(default=float('nan'), compare=False)


def trial_rng(seed, trial, stream):
    """Return the generator of ``stream`` (grid 0, noise 1) of trial ``trial``."""
    return np.random.default_rng(np.random.SeedSequence(seed, spawn_key=(trial, stream)))


def sample_grid(model, seed, trial):
    """Return the trial's grid ``X (GRID_POINTS, n_x)``, ``U (GRID_POINTS, n_u)``."""
    rng = trial_rng(seed, trial, _GRID_STREAM)
    scale = np.sqrt(GRID_VARIANCE)
    X = scale * rng.standard_normal((GRID_POINTS, model.n_x))
    U = scale * rng.standard_normal((GRID_POINTS, model.n_u))
    return X, U


def published_solver_options(path):
    """Return Clarabel's default settings, as the authors ran them, with ``path``'s changes."""
    tol = float(path['tol'])
    # Clarabel's own reduced tolerances, not the project's required accuracy.
    reduced = load_backend('clarabel').clarabel_defaults(
        ('reduced_tol_gap_abs', 'reduced_tol_gap_rel', 'reduced_tol_feas'))
    # Every published solve ends PrimalInfeasible: the infeasibility tolerances stop it.
    return {'tol_gap_abs': tol, 'tol_gap_rel': tol, 'tol_feas': tol, 'tol_infeas_abs': tol,
            'tol_infeas_rel': tol, 'max_iter': 200,
            'equilibrate_enable': True, 'presolve_enable': True,
            'chordal_decomposition_enable': bool(path['chordal']), **reduced}


def check_path(path):
    """Return ``path`` if it is a published solver path, else raise ``ValueError``."""
    if set(path) != set(PUBLISHED_PATH) or path['lmi'] not in LMI_ASSEMBLIES \
            or not isinstance(path['chordal'], bool) or not 0 < float(path['tol']) < 1:
        raise ValueError('path: expected lmi in %s, chordal a bool and 0 < tol < 1 but found '
                         '%r' % (sorted(LMI_ASSEMBLIES), path))
    return dict(path)


def published_config(formulation, gamma, departures, path=None):
    """Return the :class:`DesignConfig` of the published mode with ``departures``."""
    return DesignConfig(formulation=formulation, gamma=gamma, variant='published',
                        w_zero=departures['w_zero'],
                        z1_block='published' if departures['z1_published'] else 'paper',
                        normalisation='n' if departures['normalise_n'] else 'n_plus_1',
                        backend='clarabel',
                        solver_options=published_solver_options(path or PUBLISHED_PATH))


def sample_transitions(model, X, U, seed, trial):
    """
    Return one noisy successor of each grid point: ``f(x, u) + w``, ``w ~ N(0, W)``.

    Drawn from the trial's stream 3, apart from the grid, the noise and the design.
    """
    rng = trial_rng(seed, trial, _TRANSITION_STREAM)
    return model.step(X, U, rng.standard_normal(X.shape) @ psd_factor(model.W).T)


def learned_weights(model):
    """Return the weights a learned design is given: the protocol's ``Q``, ``R``, ``V``."""
    return {'Q': model.Q, 'R': model.R, 'V': model.V}


def project_config(mode, formulation, gamma, seed=0, vertices='jacobians', weights=None):
    """Return the :class:`DesignConfig` of the strict and relaxation modes."""
    return DesignConfig(formulation=formulation, gamma=gamma, variant='paper',
                        relax='none' if mode == 'strict' else mode, backend='clarabel',
                        seed=seed, vertices=vertices, **(weights or {}))


def certainty_equivalence_design(model, X, U, X_next):
    """Return the naive baseline's :class:`GainDesign`: one linear fit, its Riccati gain."""
    try:
        K, _, _ = certainty_equivalence_gain(X, U, X_next, model.Q, model.R)
    except ValueError:
        return GainDesign(status='bad_input')
    if not np.all(np.isfinite(K)):
        return GainDesign(status=NUMERICAL_ERROR)
    return GainDesign(status='optimal', K=K, source='solution')


def published_design(model, X, U, formulation, gamma, departures, use_hull, path=None,
                     vertices=None):
    """
    Design as the authors' notebook does (docs/numerics.md); no certificate.

    Parameters
    ----------
    model : dc_plant.model.models.PlantModel
        Supplies the Jacobians and weights.
    X, U : ndarray
        The grid.
    formulation : {'lqr', 'robust', 'dc'}
        The SDP.
    gamma : float
        DC weight.
    departures : dict
        Uses ``w_zero``, ``z1_published``, ``normalise_n`` and ``read_iterate``.
    use_hull : bool
        Pass only the hull's vertices (else every Jacobian) to the SDP.
    path : dict, optional
        The solver path (default :data:`PUBLISHED_PATH`).
    vertices : tuple, optional
        ``(A, B)`` to design on instead of the grid's models (``first_hull_dc``); the
        moments are the grid's either way.

    Returns
    -------
    GainDesign
        ``K = L Sigma^-1`` of the solution, or with ``read_iterate`` of Clarabel's last
        iterate whatever the status (``None`` only when there is no ``Sigma`` or it is
        exactly singular); never certified.

    """
    path = path or PUBLISHED_PATH
    config = published_config(formulation, gamma, departures, path)
    Q, R, V, W = config.weights(model)
    stats = data_statistics(X, U, config.resolved_normalisation)
    if vertices is not None:
        A, B = vertices
    else:
        A, B = model_vertices(model, X, U, formulation)
        if use_hull and formulation != 'lqr':
            indices = hull_of_models(A, B)
            A, B = A[indices], B[indices]
    spec = SdpSpec(formulation=formulation, A=A, B=B, Q=Q, R=R, V=V, W=W, gamma=config.gamma,
                   stats=stats, z1_block=config.resolved_z1_block, sigma_min=config.sigma_min,
                   assembly=LMI_ASSEMBLIES[path['lmi']], scale_cost=False)
    # The authors' statement and settings: the gain comes from the solver's path.
    solution = solve_spec(spec, backend='clarabel', solver_options=config.solver_options)
    Sigma, L, source = solution.Sigma, solution.L, 'solution'
    if solution.status != 'optimal':
        if not departures['read_iterate']:
            return GainDesign(status=solution.status)
        if Sigma is None and solution.iterate is not None:
            Sigma, L, source = solution.iterate.Sigma, solution.iterate.L, 'iterate'
    if Sigma is None or L is None:
        return GainDesign(status=solution.status)
    try:
        with np.errstate(all='ignore'):
            K = L @ np.linalg.inv(Sigma)
    except np.linalg.LinAlgError:
        return GainDesign(status=solution.status)
    if not departures['read_iterate'] and not np.all(np.isfinite(K)):
        return GainDesign(status=solution.status)
    # With read_iterate a non-finite K is simulated as their code would (see nan_stable).
    return GainDesign(status=solution.status, K=K, source=source)


def project_design(model, X, U, mode, formulation, gamma, seed=0, vertices='jacobians'):
    """
    Design with the project's rules: the designer's redesign; every returned gain.

    The redesign (:func:`dc_designer.core.redesign.run_redesign`) without an acceptance
    test and with a linear policy: its design's gain, whatever the publish rule says of it.
    Strict: a gain only if certified. A relaxation's gain comes with its ``basis``.
    ``seed`` seeds the model rollouts of the ``fixedpoint`` mode (unused by the others).
    With ``vertices='learned'``, ``model`` is the trial's learned model.
    """
    weights = learned_weights(model) if vertices == 'learned' else None
    result = run_redesign(X, U, model, project_config(mode, formulation, gamma, seed, vertices,
                                                      weights)).outcome.design
    if not result.has_gain:
        return GainDesign(status=result.status)
    return GainDesign(status=result.status, K=result.K, certified=bool(result.certified),
                      full_hull=bool(result.full_hull_certified), source='solution',
                      basis=result.basis)


def design_gain(model, X, U, protocol, formulation, gamma=0.0, use_hull=True, trial=0,
                vertices=None):
    """
    Design one gain under the protocol's mode.

    The ``fixedpoint`` mode's rollouts draw from ``SeedSequence([seed, trial, 2])``, a
    stream apart from the grid's (0) and the evaluation noise's (1).
    """
    if protocol.published:
        return published_design(model, X, U, formulation, gamma, protocol.departures,
                                use_hull, protocol.path, vertices)
    return project_design(model, X, U, protocol.mode, formulation, gamma,
                          design_seed(protocol.seed, trial), protocol.vertices)


def design_seed(seed, trial):
    """Return the integer seed of trial ``trial``'s design: ``SeedSequence([seed, trial, 2])``."""
    return int(np.random.SeedSequence([int(seed), int(trial), _DESIGN_STREAM])
               .generate_state(1)[0])


def trial_design_model(model, protocol, X, U, X_next, trial):
    """Return the model a trial designs on: the plant's, or the one learned from the grid."""
    if protocol.vertices == 'jacobians':
        return model
    config = project_config(protocol.mode, 'dc', 10.0, design_seed(protocol.seed, trial),
                            'learned', learned_weights(model))
    return learned_model_for(X, U, X_next, config)


def prepare_protocol(mode, seed, gammas, departures=None, record_trial=0, path=None,
                     vertices='jacobians', model_name=MODEL_NAME, model_params=None):
    """
    Return the :class:`Protocol` of a run: the once-per-run designs done here.

    The LQR gain about the origin (formulation ``'lqr'``) is designed once, on the first
    trial's grid (only the moments are taken from it, for the record). In the published
    mode with ``first_hull_dc`` the hull of the first trial's grid is kept: every trial's
    DC gain is designed on it (with that trial's moments). ``path`` is the published mode's
    solver path (default :data:`PUBLISHED_PATH`). With ``vertices='learned'`` the LQR gain is
    that of the first trial's learned model at the origin. ``model_name``, ``model_params``:
    the plant (``make_model``); the published mode runs the authors' plant only.
    """
    if mode not in MODES:
        raise ValueError('mode: expected one of %s but found %r' % (MODES, mode))
    if vertices not in VERTICES:
        raise ValueError('vertices: expected one of %s but found %r' % (VERTICES, vertices))
    if vertices == 'learned' and mode == 'published':
        raise ValueError('vertices: the published mode designs on the Jacobians (the '
                         "authors' notebook); learned vertices need another mode")
    departures = dict(default_departures(mode) if departures is None else departures)
    unknown = sorted(set(departures) - set(DEPARTURES))
    if unknown or set(departures) != set(DEPARTURES):
        raise ValueError('departures: expected the keys %s but found %s'
                         % (DEPARTURES, sorted(departures)))
    if mode != 'published' and any(departures.values()):
        raise ValueError('departures: only the published mode departs from the paper')
    if mode == 'published' and model_name != MODEL_NAME:
        raise ValueError("model: the published mode runs the authors' plant (%s) only but "
                         'found %r' % (MODEL_NAME, model_name))
    protocol = Protocol(mode=mode, seed=int(seed), gammas=tuple(float(g) for g in gammas),
                        departures=departures, lqr=GainDesign(status='pending'),
                        path=check_path(path or PUBLISHED_PATH),
                        record_trial=int(record_trial), vertices=vertices,
                        model_name=str(model_name), model_params=dict(model_params or {}))
    model = protocol.model()
    X, U = sample_grid(model, seed, 0)
    design_model = trial_design_model(model, protocol, X, U,
                                      sample_transitions(model, X, U, seed, 0), 0)
    started = time.perf_counter()
    protocol.lqr = design_gain(design_model, X, U, protocol, 'lqr')
    protocol.lqr_design_s = time.perf_counter() - started
    if protocol.published and departures['first_hull_dc']:
        A, B = model_vertices(model, X, U, 'dc')
        indices = hull_of_models(A, B)
        protocol.first_hull = (A[indices], B[indices])
    return protocol


class CommonNoise:
    """
    Generator facade that gives every closed loop of a batch the same noise draws.

    :func:`simulate_closed_loop` draws ``standard_normal((trials, n))`` each step; this
    draws ``n`` numbers and repeats them for every row, so row ``j`` of a batch equals a
    one-trial simulation of gain ``j`` with the underlying generator (test_reproduce.py).
    """

    def __init__(self, rng):
        """Wrap the generator ``rng``."""
        self._rng = rng

    def standard_normal(self, size):
        """Return ``size`` standard normals, identical along the first axis."""
        size = tuple(size)
        return np.broadcast_to(self._rng.standard_normal(size[1:]), size)


def closed_loop_verdicts(run, nan_stable=False, failure=None):
    """
    Return ``(stable, strictly_stable)`` per row of a closed-loop run.

    ``run`` is a :class:`~dc_plant.model.simulation.ClosedLoopRun`; ``failure`` a
    :class:`dc_common.failure.FailureSet` (default: ``|x|_inf >= BOUND`` alone; the
    protocol passes the model's, :func:`failure_set`). ``strictly_stable``: no state failed,
    every state finite. ``stable`` is that, or with ``nan_stable`` the authors' test: no
    *finite* state failed (states after a non-finite one are NaN in the run).
    """
    # The run does not record non-finite states, so an Inf state counts like NaN here (in
    # their code abs(Inf) >= 100 holds). Jumping from below the bound to Inf in one step
    # needs |K| of order 1e300; every finite state on the way is recorded and checked.
    failure = FailureSet(BOUND) if failure is None else failure
    X = run.X
    reached = np.any(failure.failed_finite(X), axis=1)
    strictly = np.all(np.isfinite(X), axis=(1, 2)) & ~reached
    return (~reached if nan_stable else strictly), strictly


def failure_set(model):
    """Return the protocol's failure set for ``model``: ``BOUND`` and the model's limits."""
    return FailureSet.of_model(model, BOUND)


def simulate_gains(model, gains, rng):
    """
    Simulate each gain of ``gains (C, n_u, n_x)`` once with common noise from ``rng``.

    The run stops a trial only once its state is not finite (no bound, no limits), so every
    finite state is kept; :func:`closed_loop_verdicts` applies the failure set.
    """
    with np.errstate(all='ignore'):
        return simulate_closed_loop(model, gains, STEPS, CommonNoise(rng), trials=len(gains),
                                    bound=FailureSet(np.inf))


def run_trial(model, protocol, trial):
    """Run trial ``trial`` of ``protocol`` and return its :class:`TrialOutcome`."""
    X, U = sample_grid(model, protocol.seed, trial)
    per_trial_hull = not (protocol.published and protocol.departures['first_hull_dc'])
    X_next = sample_transitions(model, X, U, protocol.seed, trial)
    design_model = trial_design_model(model, protocol, X, U, X_next, trial)
    designs = {'lqr': protocol.lqr}
    seconds = {'lqr': protocol.lqr_design_s}

    def timed(name, design, *args, **kwargs):
        started = time.perf_counter()
        designs[name] = design(*args, **kwargs)
        seconds[name] = time.perf_counter() - started

    timed('robust', design_gain, design_model, X, U, protocol, 'robust',
          use_hull=per_trial_hull, trial=trial)
    for gamma in protocol.gammas:
        timed(('dc', gamma), design_gain, design_model, X, U, protocol, 'dc', gamma,
              trial=trial, vertices=protocol.first_hull)
    if not protocol.published:
        timed('ce', certainty_equivalence_design, model, X, U, X_next)
    names = [name for name, design in designs.items() if design.designed]
    outcomes = {name: ControllerOutcome(status=design.status, designed=False, stable=False,
                                        cost=float('nan'), design_s=seconds[name])
                for name, design in designs.items()}
    trajectories = dict.fromkeys(designs)
    simulate_s = 0.0
    if names:
        gains = np.stack([designs[name].K for name in names])
        started = time.perf_counter()
        run = simulate_gains(model, gains, trial_rng(protocol.seed, trial, _NOISE_STREAM))
        simulate_s = time.perf_counter() - started
        stable, strictly = closed_loop_verdicts(run, protocol.departures['nan_stable'],
                                                failure_set(model))
        for row, name in enumerate(names):
            design = designs[name]
            cost = float(run.cost[row]) if strictly[row] else float('nan')
            outcomes[name] = ControllerOutcome(
                status=design.status, designed=True, stable=bool(stable[row]),
                cost=cost if np.isfinite(cost) else float('nan'), certified=design.certified,
                full_hull=design.full_hull, nan_only=bool(stable[row] and not strictly[row]),
                basis=design.basis, K=tuple(tuple(float(v) for v in line) for line in gains[row]),
                design_s=seconds[name])
            trajectories[name] = (run.X[row], run.U[row])
    recorded = trial == protocol.record_trial
    return TrialOutcome(index=trial, lqr=outcomes['lqr'], robust=outcomes['robust'],
                        dc={gamma: outcomes[('dc', gamma)] for gamma in protocol.gammas},
                        ce=outcomes.get('ce'),
                        grid=(X, U) if recorded else None,
                        trajectories=trajectories if recorded else None,
                        simulate_s=simulate_s)


def run_chunk(protocol, trials):
    """Run the trials ``trials`` (an iterable of indices); the unit of work of a process."""
    model = protocol.model()
    outcomes = []
    for trial in trials:
        outcomes.append(run_trial(model, protocol, int(trial)))
        report_progress(1)
    return outcomes


def split_trials(n_trials, workers):
    """
    Return contiguous chunks of ``range(n_trials)`` for ``workers`` processes.

    About eight chunks per worker (at most 50 trials each) keep the processes busy to the
    end and the progress estimate fresh; results do not depend on the split.
    """
    if n_trials <= 0:
        return []
    size = max(1, min(50, -(-n_trials // (8 * max(1, workers)))))
    return [range(start, min(n_trials, start + size)) for start in range(0, n_trials, size)]


def summarise(outcomes):
    """
    Summarise one controller's outcomes over the trials.

    Returns
    -------
    dict
        ``stable_pct``, ``no_design_pct``, ``certified_pct``, ``full_hull_pct`` (of all
        trials), ``median_cost`` over the stable trials with a finite cost (``None`` if
        none), ``cost_trials`` (how many), ``nan_only_stable`` (trials stable only by the
        ``nan_stable`` rule), ``design_status`` ``{status: count}`` and ``by_basis``:
        per basis of the returned gains, ``{trials, stable, stable_pct}`` (of those trials).

    """
    n = len(outcomes)
    costs = [o.cost for o in outcomes if o.stable and np.isfinite(o.cost)]
    status = {}
    for outcome in outcomes:
        status[outcome.status] = status.get(outcome.status, 0) + 1

    def pct(count):
        return 100.0 * count / n if n else 0.0

    return {
        'stable_pct': pct(sum(o.stable for o in outcomes)),
        'no_design_pct': pct(sum(not o.designed for o in outcomes)),
        'certified_pct': pct(sum(o.certified for o in outcomes)),
        'full_hull_pct': pct(sum(o.full_hull for o in outcomes)),
        'median_cost': float(np.median(costs)) if costs else None,
        'cost_trials': len(costs),
        'nan_only_stable': int(sum(o.nan_only for o in outcomes)),
        'design_status': dict(sorted(status.items())),
        'by_basis': by_basis(outcomes),
    }


def by_basis(outcomes):
    """Return, per basis of the designed gains, the trials, the stable ones and their %."""
    table = {}
    for outcome in outcomes:
        if outcome.designed:
            row = table.setdefault(outcome.basis, {'trials': 0, 'stable': 0})
            row['trials'] += 1
            row['stable'] += int(outcome.stable)
    for row in table.values():
        row['stable_pct'] = 100.0 * row['stable'] / row['trials']
    return dict(sorted(table.items()))


def difference_se_pct(pct, trials, other_pct, other_trials):
    """Return the standard error of the difference of two independent proportions, in pp."""
    first = binomial_se_pct(pct, trials)
    second = binomial_se_pct(other_pct, other_trials)
    return float(np.hypot(first, second))


def binomial_se_pct(pct, trials):
    """Return the binomial standard error ``sqrt(p (1 - p) / trials)`` in percentage points."""
    p = pct / 100.0
    return 100.0 * float(np.sqrt(max(p * (1.0 - p), 0.0) / trials)) if trials else None
