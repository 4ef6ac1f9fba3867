r"""
A damped pendulum as a *user* plant model: the example of ``docs/plant_models.md``.

It lives outside the registry of :mod:`dc_plant.model.models` on purpose: the nodes and
tools load it by name, ``model: 'dc_plant.examples.pendulum:DampedPendulum'``, with its
constructor's arguments in ``model_params`` (``'{mass: 2.0, dt: 0.05}'``), as they load a
class of the user's own package. Euler-discretised, with the state ``x = [angle, rate]``
measured from the hanging equilibrium and a torque input:

.. math::

    \theta_{k+1} = \theta_k + h \omega_k, \qquad
    \omega_{k+1} = \omega_k + h \left(-\frac{g}{l}\sin\theta_k - \frac{c}{m l^2}\omega_k
    + \frac{u_k}{m l^2}\right).
"""

from dc_plant.model.models import PlantModel
import numpy as np


class DampedPendulum(PlantModel):
    """
    A damped pendulum with torque input (see the module docstring).

    Parameters
    ----------
    mass, length, damping : float
        ``m`` (kg), ``l`` (m) and the viscous damping ``c`` (N m s), all positive.
    dt : float
        The step ``h`` in seconds.
    gravity : float
        ``g`` in m/s^2.
    noise : float
        Standard deviation of the process noise on each state per step.

    """

    name = 'damped_pendulum'
    n_x = 2
    n_u = 1

    def __init__(self, mass=1.0, length=1.0, damping=0.5, dt=0.05, gravity=9.81, noise=0.01):
        values = {'mass': mass, 'length': length, 'damping': damping, 'dt': dt,
                  'gravity': gravity, 'noise': noise}
        for key, value in values.items():
            if isinstance(value, bool) or not isinstance(value, (int, float)) or \
                    not np.isfinite(value) or value < 0 or (value == 0 and key != 'noise'):
                raise ValueError('%s: expected a positive number but found %r' % (key, value))
        self.mass, self.length, self.damping = float(mass), float(length), float(damping)
        self.dt, self.gravity, self.noise = float(dt), float(gravity), float(noise)
        self.Q = np.diag([1.0, 0.1])
        self.R = np.array([[0.1]])
        self.V = np.array([[0.01]])
        self.W = self.noise ** 2 * np.eye(2)

    @property
    def inertia(self):
        """Return ``m l^2``."""
        return self.mass * self.length ** 2

    def drift(self, x, u):
        """Return the Euler step of the pendulum over leading axes."""
        theta, omega = x[..., 0], x[..., 1]
        accel = (-self.gravity / self.length * np.sin(theta)
                 - self.damping / self.inertia * omega + u[..., 0] / self.inertia)
        return np.stack([theta + self.dt * omega, omega + self.dt * accel], axis=-1)

    def jacobians(self, x, u):
        """Return the analytic Jacobians of :meth:`drift`."""
        x = np.asarray(x, dtype=float)
        u = np.asarray(u, dtype=float)
        batch = np.broadcast_shapes(x.shape[:-1], u.shape[:-1])
        A = np.zeros(batch + (2, 2))
        A[..., 0, 0] = 1.0
        A[..., 0, 1] = self.dt
        A[..., 1, 0] = -self.dt * self.gravity / self.length * np.cos(x[..., 0])
        A[..., 1, 1] = 1.0 - self.dt * self.damping / self.inertia
        B = np.zeros(batch + (2, 1))
        B[..., 1, 0] = self.dt / self.inertia
        return A, B
