"""
The interface every plant model keeps (:class:`PlantModel`); see :mod:`dc_plant.model.models`.

This module never imports rclpy.
"""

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
    u_min, u_max : ndarray of shape (n_u,), or None
        The model's own input limits (``-inf``/``inf``: none on that side), e.g. a MuJoCo
        actuator's ``ctrlrange``; ``None`` (the default): the model has none. The plant node
        applies them when its ``u_min``/``u_max`` parameters are left empty.

    """

    name = 'abstract'
    n_x = 0
    n_u = 0
    u_min = None
    u_max = None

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
