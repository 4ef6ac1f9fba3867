"""
The plant as a ros2_control robot: joint states out, forward-command controls in (no rclpy).

With ``interface: ros2_control`` the plant node plays the robot a ``dc_bridge`` drives,
instead of speaking the loop's ``/dc/state`` and ``/dc/input`` itself:

- it publishes ``sensor_msgs/JointState`` on ``joint_state_topic`` at ``rate_hz``, as
  ros2_control's ``joint_state_broadcaster`` does: ``name`` the model's chosen joints,
  ``position`` and ``velocity`` their absolute values (the plant's published state
  ``x_eq + xi``, whose ``x_eq`` defaults here to the model's keyframe), stamped with the
  node's clock;
- it takes ``std_msgs/Float64MultiArray`` on ``/<command_controller>/commands``, as a
  ``forward_command_controller`` does: one absolute ``ctrl`` per chosen actuator, in their
  order (``u_eq`` defaults to the keyframe's ``ctrl``). The newest command is applied from the
  next step on, and held until another comes, as a robot's command interface holds it.

Only a model with named joints and actuators can play a robot: a MuJoCo model
(:class:`dc_plant.model.mujoco_plant.MujocoPlant`), whose ``keyframe_state`` and
``keyframe_input`` give the operating point.
"""

from dataclasses import dataclass

from dc_common.parameters import ParameterError
import numpy as np

INTERFACES = ('loop', 'ros2_control')


class CommandError(ValueError):
    """A command is refused; the message says what is wrong."""


@dataclass(frozen=True)
class RobotInterface:
    """
    The joint and actuator names of a robot plant, and what its messages carry.

    Attributes
    ----------
    joint_names : tuple of str
        ``JointState.name``: the model's chosen joints, in state order.
    actuator_names : tuple of str
        The actuators one command's values drive, in order.
    keyframe_state, keyframe_input : ndarray
        The operating point's absolute joint positions then velocities, and ``ctrl``.

    """

    joint_names: tuple
    actuator_names: tuple
    keyframe_state: np.ndarray
    keyframe_input: np.ndarray

    @classmethod
    def of_model(cls, model, model_name):
        """
        Return the interface of ``model``.

        Raises
        ------
        ParameterError
            (``interface``) The model has no named joints and actuators.

        """
        needed = ('joint_names', 'actuator_names', 'keyframe_state', 'keyframe_input')
        if not all(hasattr(model, name) for name in needed):
            raise ParameterError('interface', "'ros2_control' needs a model with named joints "
                                 'and actuators (a MuJoCo model) but model %r has none'
                                 % model_name)
        state = np.asarray(model.keyframe_state, dtype=float).reshape(-1)
        inputs = np.asarray(model.keyframe_input, dtype=float).reshape(-1)
        joints, actuators = tuple(model.joint_names), tuple(model.actuator_names)
        if state.size != 2 * len(joints) or state.size != model.n_x or \
                inputs.size != len(actuators) or inputs.size != model.n_u:
            raise ParameterError('interface', "'ros2_control' needs each joint's position "
                                 'and velocity as the state and one input per actuator, but '
                                 'model %r has n_x=%d for %d joints and n_u=%d for %d actuators'
                                 % (model_name, model.n_x, len(joints), model.n_u,
                                    len(actuators)))
        return cls(joint_names=joints, actuator_names=actuators, keyframe_state=state,
                   keyframe_input=inputs)

    def joint_state(self, published_state):
        """Return ``(position, velocity)`` lists of the plant's published (absolute) state."""
        half = len(self.joint_names)
        values = [float(value) for value in published_state]
        return values[:half], values[half:]

    def command_input(self, data):
        """
        Return one ``Float64MultiArray``'s ``data`` as the plant's input ``u``.

        Raises
        ------
        CommandError
            Not one finite value per actuator.

        """
        u = np.asarray(data, dtype=float).reshape(-1)
        if u.size != len(self.actuator_names):
            raise CommandError('command: expected %d values (actuators %s) but found %d'
                               % (len(self.actuator_names), ', '.join(self.actuator_names),
                                  u.size))
        if not np.all(np.isfinite(u)):
            raise CommandError('command: NaN or Inf in %s' % u.tolist())
        return u
