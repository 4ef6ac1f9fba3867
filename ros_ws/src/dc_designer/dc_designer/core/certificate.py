r"""
Certificate of a gain on a set of models, computed independently of the solver.

For ``u = K x + v`` and each model ``(A_i, B_i)`` (the design passes the models at *every*
recorded point, not only their hull's vertices: the conditions below are concave in
``(A, B)``, so they hold on the hull exactly when they hold at its vertices, and checking
every point costs little and makes the certificate independent of the hull code), with
``A_cl = A_i + B_i K``, both of

1. the cost bound of the SDP, in the original variables,

   .. math::

       \Sigma - A_{cl} \Sigma A_{cl}^\top - B_i V B_i^\top - W \succeq
       -\mathrm{tol}\, \lVert \Sigma \rVert_2 I,

   active at the optimum, so a tolerance is right here (``tol`` relative, default
   ``1e-6``, a few orders above Clarabel's ``1e-8`` feasibility tolerance to absorb the
   ``K = L Sigma^-1`` recovery);
2. a strict Lyapunov decrease with a stated margin ``m > 0``,

   .. math::

       \lambda_{min}(\Sigma - A_{cl} \Sigma A_{cl}^\top) \ge m \lVert \Sigma \rVert_2,

   which does not lean on ``W > 0`` (with ``W = 0`` and one input, ``B V B'`` has rank 1
   and the cost bound alone allows no decrease in some direction). It makes ``Sigma`` a
   common quadratic Lyapunov function of ``x+ = A_cl x`` over the models checked, so every
   ``A_cl`` is Schur; the spectral radii are reported, not tested.

``Sigma`` must be symmetric positive definite and ``K`` finite. What is proven is the
quadratic stability of the difference inclusion of the models checked (for the
gain-scheduling case, the Jacobians at the recorded points), not of the nonlinear plant.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

DEFAULT_REL_TOL = 1e-6
# Relative margin m of the strict decrease (ten times the cost bound's tolerance).
DEFAULT_DECREASE_MARGIN = 1e-5


@dataclass(frozen=True)
class Certificate:
    """
    Outcome of :func:`certify`.

    Attributes
    ----------
    certified : bool
        Both checks hold at every model checked.
    reason : str or None
        Why not, naming the model and by how much.
    lmi_margin : ndarray, shape (m,)
        Per model, smallest eigenvalue of the cost bound's residual over ``||Sigma||``.
    decrease_margin : ndarray, shape (m,)
        Per model, ``lambda_min(Sigma - A_cl Sigma A_cl') / ||Sigma||``.
    spectral_radius : ndarray, shape (m,)
        Per model, spectral radius of ``A_i + B_i K``.
    rel_tol : float
        Tolerance used on the LMI margin.
    margin : float
        Margin required of the decrease.

    """

    certified: bool
    reason: Optional[str]
    lmi_margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    spectral_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rel_tol: float = DEFAULT_REL_TOL
    decrease_margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    margin: float = DEFAULT_DECREASE_MARGIN

    @property
    def passed(self):
        """Per model, whether both conditions hold there."""
        return (self.lmi_margin >= -self.rel_tol) & (self.decrease_margin >= self.margin)

    @property
    def worst_lmi_margin(self):
        """Smallest LMI margin over the models (``nan`` when none were checked)."""
        return float(np.min(self.lmi_margin)) if self.lmi_margin.size else float('nan')

    @property
    def max_spectral_radius(self):
        """Largest closed-loop spectral radius (``nan`` when none were checked)."""
        return float(np.max(self.spectral_radius)) if self.spectral_radius.size else \
            float('nan')


def _symmetric(M):
    return 0.5 * (M + np.swapaxes(M, -1, -2))


def lyapunov_margins(K, Sigma, A, B, V, W):
    """Return per-model ``lambda_min(Sigma - A_cl Sigma A_cl' - B V B' - W) / ||Sigma||``."""
    A_cl = A + B @ K
    residual = Sigma - A_cl @ Sigma @ np.swapaxes(A_cl, -1, -2) \
        - B @ V @ np.swapaxes(B, -1, -2) - W
    return np.linalg.eigvalsh(_symmetric(residual))[..., 0] / np.linalg.norm(Sigma, 2)


def decrease_margins(K, Sigma, A, B):
    """Return per-model ``lambda_min(Sigma - A_cl Sigma A_cl') / ||Sigma||``."""
    A_cl = A + B @ K
    residual = Sigma - A_cl @ Sigma @ np.swapaxes(A_cl, -1, -2)
    return np.linalg.eigvalsh(_symmetric(residual))[..., 0] / np.linalg.norm(Sigma, 2)


def spectral_radii(K, A, B):
    """Return per-model spectral radius of ``A_i + B_i K``."""
    return np.max(np.abs(np.linalg.eigvals(A + B @ K)), axis=-1)


def certify(K, Sigma, A, B, V, W, rel_tol=DEFAULT_REL_TOL, margin=DEFAULT_DECREASE_MARGIN):
    """
    Certify ``K`` (with Lyapunov matrix ``Sigma``) on the models ``A (m, n, n)``, ``B``.

    Returns
    -------
    Certificate

    """
    settings = {'rel_tol': rel_tol, 'margin': margin}
    if K is None or not np.all(np.isfinite(K)):
        return Certificate(False, 'K has non-finite entries', **settings)
    if Sigma is None or not np.all(np.isfinite(Sigma)):
        return Certificate(False, 'Sigma has non-finite entries', **settings)
    K = np.asarray(K, dtype=float)
    Sigma = _symmetric(Sigma)
    smallest = float(np.min(np.linalg.eigvalsh(Sigma)))
    if smallest <= 0:
        return Certificate(False, 'Sigma is not positive definite (smallest eigenvalue %.3g)'
                           % smallest, **settings)
    margins = lyapunov_margins(K, Sigma, A, B, V, W)
    decrease = decrease_margins(K, Sigma, A, B)
    reasons = []
    worst = int(np.argmin(margins))
    if margins[worst] < -rel_tol:
        reasons.append('cost bound fails at model %d by %.3g (relative to ||Sigma||, '
                       'tolerance %.1g); %d of %d models fail'
                       % (worst, -margins[worst], rel_tol, int(np.sum(margins < -rel_tol)),
                          margins.size))
    slowest = int(np.argmin(decrease))
    if decrease[slowest] < margin:
        reasons.append('Lyapunov decrease at model %d is %.3g of ||Sigma||, below the margin '
                       '%.1g; %d of %d models fall short'
                       % (slowest, decrease[slowest], margin, int(np.sum(decrease < margin)),
                          decrease.size))
    return Certificate(certified=not reasons, reason='; '.join(reasons) or None,
                       lmi_margin=margins, spectral_radius=spectral_radii(K, A, B),
                       decrease_margin=decrease, **settings)
