"""
The redesign: design on the recorded data, the acceptance test, the publish rule, stage two.

:func:`run_redesign` is the designer's whole redesign, what the designer node's solver
process runs on a service call (:mod:`dc_designer.node.worker`), what ``iterate`` runs after
each block of its offline loop and what ``reproduce``'s protocol runs for the project's
designs: one :func:`redesign_step`, the publish rule (:func:`publish_decision`) on its gain
and, with ``offset='two_stage'``, stage two's ``u_bar`` for the gain to publish
(:func:`dc_designer.core.affine.offset_for_design`), answered as one
:class:`RedesignReply` (its :meth:`~RedesignReply.to_json_dict` is the node's reply).

:func:`redesign_step` is the design and the acceptance test: its settings and rule
(:class:`Acceptance`), or none; the gain in force (:class:`FittedGain`, the least-squares fit
of the pairs recorded under it); the rollouts start from the newest states recorded under it.

Why the node fits the gain in force: the designer sees only ``/dc/state`` and ``/dc/input``.
The gain it published last may have been refused by the controller, replaced by a
``ros2 param set``, or never published (the initial ``K0``); the fit of ``u_k`` on ``x_k``
over the pairs recorded since the last publication (less the first
:data:`SWITCH_MARGIN_PAIRS`, the switch itself) is the gain that produced the data, up to the
exploration noise. ``iterate`` fits it the same way, so its figures measure the node's path.
"""

from dataclasses import dataclass, replace
import time
from typing import Optional

from dc_designer.core.acceptance import AcceptanceConfig, check_gain, fit_gain_in_force
from dc_designer.core.affine import check_offset_mode, offset_for_design, OffsetDesign
from dc_designer.core.design import learned_model_of_data
from dc_designer.core.full_design import design_from_data
from dc_designer.core.identification import LearnedModel
import numpy as np

# The gain in force is fitted to the pairs recorded since the last published gain, skipping
# the first SWITCH_MARGIN_PAIRS of them (the switch itself), from at least MIN_FIT_PAIRS.
SWITCH_MARGIN_PAIRS = 20
MIN_FIT_PAIRS = 50


@dataclass(frozen=True)
class FittedGain:
    """
    The gain in force, fitted to the newest pairs recorded under it.

    ``pairs_under_gain`` is the number of pairs recorded since the last published gain
    (``None``: all the pairs are under the gain in force).
    """

    pairs_under_gain: Optional[int] = None


@dataclass(frozen=True)
class Acceptance:
    """
    The acceptance test of a redesign step.

    Attributes
    ----------
    config : AcceptanceConfig
        Rollouts, horizon, steps, bound, start states.
    rule : {'improve', 'fewer_divergences'}
        See :func:`dc_designer.core.acceptance.check_gain`.

    """

    config: AcceptanceConfig
    rule: str = 'improve'


@dataclass(frozen=True)
class RedesignOutcome:
    """
    What one redesign step decided.

    Attributes
    ----------
    design : DesignResult
        The design on the data.
    K : ndarray or None
        The gain to apply (the design's, or the step the acceptance test took), or ``None``.
    acceptance : AcceptanceResult or None
        The test, when it ran.
    fitted_pairs : int or None
        Pairs the gain in force was fitted to (:class:`FittedGain`).
    fit_residual_std : ndarray or None
        Standard deviation of ``u - K x`` over them.
    refusal : str or None
        Why the acceptance test gave no gain (``None`` when it did not run or took a step).
    tested : bool
        The acceptance test was asked for (it ran, or the gain in force could not be had).
    model : PlantModel or None
        The model the design and the test used (the learned one with learned vertices;
        ``None`` when none could be learned).

    """

    design: object
    K: Optional[np.ndarray]
    acceptance: object = None
    fitted_pairs: Optional[int] = None
    fit_residual_std: Optional[np.ndarray] = None
    refusal: Optional[str] = None
    tested: bool = False
    model: object = None

    @property
    def has_gain(self):
        """Tell whether there is a gain to apply."""
        return self.K is not None

    @property
    def validation(self):
        """Return the applied gain's validation: the acceptance test's, else the design's."""
        if self.acceptance is not None and self.acceptance.validation is not None:
            return self.acceptance.validation
        return self.design.validation if self.K is not None and not self.tested else None

    @property
    def basis(self):
        """
        Return what stands behind the gain to apply: ``'certificate'``, ``'validation'``.

        ``'certificate'`` for the design's own certified gain (a trust-region step
        ``alpha < 1`` is a different gain: the certificate does not carry over);
        ``'validation'`` when its validation's bound is at most the design's
        ``max_divergence``; else ``'none'``.
        """
        if self.K is None:
            return 'none'
        design_gain = self.design.K is not None and np.array_equal(
            np.asarray(self.K, dtype=float), np.asarray(self.design.K, dtype=float))
        if design_gain and self.design.certified:
            return 'certificate'
        validation = self.validation
        if validation is not None and validation.passes(self.design.max_divergence):
            return 'validation'
        return 'none'

    def acceptance_record(self):
        """Return the ``accept`` object of the node's reply (``None`` without a test)."""
        if not self.tested:
            return None
        if self.acceptance is None:
            return {'accepted': False, 'reason': self.refusal}
        record = self.acceptance.to_json_dict()
        if self.fitted_pairs is not None:
            record.update(fitted_pairs=self.fitted_pairs,
                          fit_residual_std=np.asarray(self.fit_residual_std).tolist())
        return record

    def published_gain(self, allow_unproven=False):
        """Return the gain the publish rule lets out (:func:`publish_decision`), or ``None``."""
        return None if publish_decision(self, allow_unproven) is None else self.K

    def to_json_dict(self, allow_unproven=False):
        """
        Return the design's JSON object, with the publish rule's verdict and the test's record.

        ``publish_basis`` (:func:`publish_decision` with ``allow_unproven``, ``'none'`` when
        nothing is published), ``publish_validation`` and, for a gain the rule holds back,
        ``not_published``. With a test: ``accept`` (its record), ``K_published`` (the gain the
        test took, or ``None``) and, for a refusal, ``reason`` says so.
        """
        body = self.design.to_json_dict()
        decision = publish_decision(self, allow_unproven)
        body['publish_basis'] = decision or 'none'
        validation = self.validation
        body['publish_validation'] = None if validation is None else validation.to_json_dict()
        if self.K is not None and decision is None:
            body['not_published'] = ('the gain has no certificate and no validation with a '
                                     'divergence bound <= %g (publish_unproven is false)'
                                     % self.design.max_divergence)
        if not self.tested:
            return body
        if self.K is None:
            body['reason'] = 'refused by the acceptance test: %s' % self.refusal
        body['accept'] = self.acceptance_record()
        body['K_published'] = None if self.K is None else np.asarray(self.K).tolist()
        return body


def _gain_in_force(X, U, incumbent, starts_cap):
    """Return ``(K, n_fit, residual_std)`` of the gain in force (``ValueError`` if unknown)."""
    available = len(X) if incumbent.pairs_under_gain is None else \
        min(len(X), max(0, int(incumbent.pairs_under_gain) - SWITCH_MARGIN_PAIRS))
    n_fit = min(available, starts_cap)
    K, residual_std = fit_gain_in_force(X[len(X) - n_fit:], U[len(U) - n_fit:], MIN_FIT_PAIRS)
    return K, n_fit, residual_std


def redesign_step(X, U, model, config, incumbent=None, acceptance=None, seed=0, X_next=None):
    """
    Design on ``X, U``; with ``acceptance``, apply only the step the test takes.

    Parameters
    ----------
    X, U : ndarray
        The recorded pairs, oldest first.
    model : dc_plant.model.models.PlantModel
        The design's model (Jacobians, weights) and the acceptance test's rollouts.
    config : DesignConfig
        The design settings (its ``seed`` seeds a ``fixedpoint`` design's rollouts).
    incumbent : FittedGain, optional
        Which pairs were recorded under the gain in force (needed with ``acceptance``).
    acceptance : Acceptance, optional
        The acceptance test; ``None``: a design's gain is applied as it is.
    seed : int
        Seed of the acceptance test's draws.
    X_next : ndarray, optional
        Successors of the pairs (NaN rows: none); with ``config.vertices == 'learned'`` the
        model is learned from them first (:func:`~dc_designer.core.design.
        learned_model_of_data`) and both the design and the acceptance test's rollouts use
        it, not ``model``.

    Returns
    -------
    RedesignOutcome

    """
    if config.vertices == 'learned' and not isinstance(model, LearnedModel):
        # The refusal (bad_input, the reason) is the design's, as for any bad data.
        model, failure = learned_model_of_data(X, U, X_next, config, time.perf_counter())
        if failure is not None:
            return RedesignOutcome(design=failure, K=None)
    design = design_from_data(X, U, model, config)
    K = None if not design.has_gain else np.asarray(design.K, dtype=float)
    if acceptance is None or K is None:
        return RedesignOutcome(design=design, K=K, model=model)
    return RedesignOutcome(design=design, model=model,
                           **accepted_step(X, U, model, K, incumbent, acceptance, seed))


def accepted_step(X, U, model, K, incumbent, acceptance, seed):
    """
    Run the acceptance test of the gain ``K`` against the gain in force fitted to ``X, U``.

    What :func:`redesign_step` does with a design's gain, for any gain (``iterate``'s
    certainty-equivalence baseline tests its own the same way).

    Returns
    -------
    dict
        The :class:`RedesignOutcome` fields ``K`` (the step the test took, or ``None``),
        ``acceptance``, ``fitted_pairs``, ``fit_residual_std``, ``refusal`` and ``tested``.

    """
    try:
        K_in_force, n_fit, residual_std = _gain_in_force(X, U, incumbent,
                                                         acceptance.config.starts)
    except ValueError as error:
        return {'K': None, 'tested': True, 'refusal': 'the gain in force: %s' % error}
    starts = X[len(X) - n_fit:]
    try:
        check = check_gain(model, K_in_force, K, starts, acceptance.config, seed,
                           rule=acceptance.rule)
    except ValueError as error:  # e.g. actuator limits of another size than the data's n_u
        return {'K': None, 'tested': True, 'refusal': 'the acceptance test: %s' % error}
    return {'K': None if not check.accepted else np.asarray(check.K, dtype=float),
            'acceptance': check, 'fitted_pairs': n_fit, 'fit_residual_std': residual_std,
            'tested': True, 'refusal': None if check.accepted else check.reason}


@dataclass(frozen=True)
class RedesignReply:
    """
    One whole redesign: the step's outcome, the publish rule's verdict and stage two.

    Attributes
    ----------
    outcome : RedesignOutcome
        The design and the acceptance test (:func:`redesign_step`).
    publish_unproven : bool
        The publish rule lets a gain with no basis out too (``'user_override'``).
    offset : OffsetDesign or None
        Stage two's record, when it ran (``offset='two_stage'`` and a gain to publish).

    """

    outcome: RedesignOutcome
    publish_unproven: bool = False
    offset: Optional[OffsetDesign] = None

    @property
    def publish_basis(self):
        """Return the basis the gain is published on (:func:`publish_decision`), or ``None``."""
        return publish_decision(self.outcome, self.publish_unproven)

    @property
    def K(self):
        """Return the gain to publish, or ``None``: the publish rule lets none out."""
        return self.outcome.published_gain(self.publish_unproven)

    @property
    def u_bar(self):
        """Return the affine policy's ``u_bar`` stage two kept, or ``None``: a linear policy."""
        return self.offset.u_bar if self.offset is not None and self.offset.applied else None

    @property
    def elapsed_s(self):
        """Return the wall time of the design, the acceptance test and stage two."""
        outcome = self.outcome
        return float(outcome.design.total_time_s
                     + (0.0 if outcome.acceptance is None else outcome.acceptance.elapsed_s)
                     + (0.0 if self.offset is None else self.offset.elapsed_s))

    def to_json_dict(self):
        """
        Return the reply's JSON object: the node's ``/dc_designer/redesign`` reply.

        :meth:`RedesignOutcome.to_json_dict` with the publish rule, and ``offset`` (stage
        two's record) when stage two ran. The node adds its own keys (``iteration``,
        ``samples``, ``published``, ...).
        """
        body = self.outcome.to_json_dict(self.publish_unproven)
        if self.offset is not None:
            body['offset'] = self.offset.to_json_dict()
        return body


def run_redesign(X, U, model, config, incumbent=None, acceptance=None, seed=0, X_next=None,
                 publish_unproven=False, offset='zero', limits=((), ())):
    """
    Run the designer's redesign: the step, the publish rule, stage two if asked.

    Parameters
    ----------
    X, U, model, config, incumbent, acceptance, seed, X_next :
        As :func:`redesign_step` (``seed`` also seeds stage two's guard).
    publish_unproven : bool
        Publish a gain with no certificate and no passing validation too.
    offset : {'zero', 'two_stage'}
        ``'two_stage'``: after a gain to publish, stage two's ``u_bar``
        (:func:`dc_designer.core.affine.offset_for_design`) on the model the design used,
        judged on the acceptance test's rollouts (without a test: the default
        :class:`~dc_designer.core.acceptance.AcceptanceConfig` with ``limits``).
    limits : tuple
        The actuator limits ``(u_min, u_max)`` of stage two's guard without an acceptance
        test (empty: none; with a test, its own apply).

    Returns
    -------
    RedesignReply

    """
    check_offset_mode(offset)
    reply = RedesignReply(redesign_step(X, U, model, config, incumbent, acceptance, seed,
                                        X_next),
                          publish_unproven=bool(publish_unproven))
    if offset != 'two_stage' or reply.K is None:
        return reply
    guard = acceptance.config if acceptance is not None else \
        AcceptanceConfig(u_min=tuple(limits[0]), u_max=tuple(limits[1]))
    outcome = reply.outcome
    return replace(reply, offset=offset_for_design(outcome.model, reply.K, outcome.design, X,
                                                   U, config, guard, seed=int(seed)))


def publish_decision(outcome, allow_unproven=False):
    """
    Return the basis on which the gain of ``outcome`` is published, or ``None``: not at all.

    The rule of ``docs/interfaces.md``: a certified gain (``'certificate'``), or a gain
    whose validation bounds the divergence probability by at most ``max_divergence``
    (``'validation'``); any other gain only when the user asked for it
    (``allow_unproven``: ``'user_override'``).
    """
    if outcome.K is None:
        return None
    basis = outcome.basis
    if basis != 'none':
        return basis
    return 'user_override' if allow_unproven else None


def publish_statement(body):
    """Return the one-line basis of a reply ``body``: the claim its published gain carries."""
    basis = body.get('publish_basis', 'none')
    if basis == 'certificate':
        return 'certified on %s' % body.get('certified_scope')
    validation = body.get('publish_validation')
    if basis == 'validation' and validation:
        text = ('validated: %d of %d rollouts diverged, divergence probability <= %.3g at '
                '%g %%' % (validation['diverged'], validation['rollouts'],
                           validation['divergence_upper'], 100 * validation['confidence']))
        if validation.get('saturates_often'):
            text += ('; the gain saturates often (an input at its limit on %.0f %% of the '
                     'steps)' % (100 * validation['saturated']))
        return text
    if basis == 'user_override':
        return 'published on request (publish_unproven): no certificate, no passing validation'
    return body.get('not_published') or body.get('statement') or 'no gain'


def designer_acceptance(rollouts, horizon, limits=((), ())):
    """
    Return the acceptance test of the designer node's ``accept: simulate``.

    ``rollouts`` rollouts of ``horizon`` steps from the newest 500 states recorded under the
    gain in force, the ``'improve'`` rule, and the accepted gain validated on as many fresh
    rollouts. ``iterate --accept simulate`` runs the same. ``limits`` are the actuator
    limits ``(u_min, u_max)`` every rollout clips the inputs to (empty: none).
    """
    return Acceptance(config=AcceptanceConfig(rollouts=rollouts, horizon=horizon,
                                              u_min=tuple(limits[0]), u_max=tuple(limits[1])))
