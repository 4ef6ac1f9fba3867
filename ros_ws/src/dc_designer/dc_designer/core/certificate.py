r"""
Certificate of a gain on a vertex set, computed independently of the solver.

For ``u = K x + v`` and each vertex ``(A_i, B_i)`` with ``A_cl = A_i + B_i K``:

1. the quadratic-stability (Lyapunov) inequality of the SDP, in the original variables,

   .. math::

       \Sigma - A_{cl} \Sigma A_{cl}^\top - B_i V B_i^\top - W \succeq
       -\mathrm{tol}\, \lVert \Sigma \rVert_2 I,

   with ``tol`` relative (default ``1e-6``, a few orders above Clarabel's ``1e-8``
   feasibility tolerance to absorb the ``K = L Sigma^-1`` recovery);
2. as a separate check, the spectral radius of every ``A_cl`` is below 1.

``Sigma`` must be symmetric positive definite and ``K`` finite.
"""

from dataclasses import dataclass, field
from typing import Optional

import numpy as np

DEFAULT_REL_TOL = 1e-6


@dataclass(frozen=True)
class Certificate:
    """
    Outcome of :func:`certify`.

    Attributes
    ----------
    certified : bool
        Both checks hold at every vertex checked.
    reason : str or None
        Why not, naming the vertex and by how much.
    lmi_margin : ndarray, shape (m,)
        Per vertex, smallest eigenvalue of the Lyapunov residual divided by ``||Sigma||``.
    spectral_radius : ndarray, shape (m,)
        Per vertex, spectral radius of ``A_i + B_i K``.
    rel_tol : float
        Tolerance used on the LMI margin.

    """

    certified: bool
    reason: Optional[str]
    lmi_margin: np.ndarray = field(default_factory=lambda: np.zeros(0))
    spectral_radius: np.ndarray = field(default_factory=lambda: np.zeros(0))
    rel_tol: float = DEFAULT_REL_TOL

    @property
    def worst_lmi_margin(self):
        """Smallest LMI margin over the vertices (``nan`` when none were checked)."""
        return float(np.min(self.lmi_margin)) if self.lmi_margin.size else float('nan')

    @property
    def max_spectral_radius(self):
        """Largest closed-loop spectral radius (``nan`` when none were checked)."""
        return float(np.max(self.spectral_radius)) if self.spectral_radius.size else \
            float('nan')


def lyapunov_margins(K, Sigma, A, B, V, W):
    """Return per-vertex ``lambda_min(Sigma - A_cl Sigma A_cl' - B V B' - W) / ||Sigma||``."""
    A_cl = A + B @ K
    residual = Sigma - A_cl @ Sigma @ np.swapaxes(A_cl, -1, -2) \
        - B @ V @ np.swapaxes(B, -1, -2) - W
    residual = 0.5 * (residual + np.swapaxes(residual, -1, -2))
    return np.linalg.eigvalsh(residual)[..., 0] / np.linalg.norm(Sigma, 2)


def spectral_radii(K, A, B):
    """Return per-vertex spectral radius of ``A_i + B_i K``."""
    return np.max(np.abs(np.linalg.eigvals(A + B @ K)), axis=-1)


def certify(K, Sigma, A, B, V, W, rel_tol=DEFAULT_REL_TOL):
    """
    Certify ``K`` (with Lyapunov matrix ``Sigma``) on the vertices ``A (m, n, n)``, ``B``.

    Returns
    -------
    Certificate

    """
    if K is None or not np.all(np.isfinite(K)):
        return Certificate(False, 'K has non-finite entries', rel_tol=rel_tol)
    if Sigma is None or not np.all(np.isfinite(Sigma)):
        return Certificate(False, 'Sigma has non-finite entries', rel_tol=rel_tol)
    K = np.asarray(K, dtype=float)
    Sigma = 0.5 * (Sigma + Sigma.T)
    smallest = float(np.min(np.linalg.eigvalsh(Sigma)))
    if smallest <= 0:
        return Certificate(False, 'Sigma is not positive definite (smallest eigenvalue %.3g)'
                           % smallest, rel_tol=rel_tol)
    margins = lyapunov_margins(K, Sigma, A, B, V, W)
    radii = spectral_radii(K, A, B)
    reasons = []
    worst = int(np.argmin(margins))
    if margins[worst] < -rel_tol:
        reasons.append('Lyapunov inequality fails at vertex %d by %.3g (relative to ||Sigma||, '
                       'tolerance %.1g); %d of %d vertices fail'
                       % (worst, -margins[worst], rel_tol, int(np.sum(margins < -rel_tol)),
                          margins.size))
    fastest = int(np.argmax(radii))
    if radii[fastest] >= 1.0:
        reasons.append('closed loop at vertex %d has spectral radius %.6f >= 1; %d of %d '
                       'vertices unstable' % (fastest, radii[fastest],
                                              int(np.sum(radii >= 1.0)), radii.size))
    return Certificate(certified=not reasons, reason='; '.join(reasons) or None,
                       lmi_margin=margins, spectral_radius=radii, rel_tol=rel_tol)
