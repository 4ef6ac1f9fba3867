"""
The QoS profiles of the loop's topics (:mod:`dc_common.contract` holds their names).

- :data:`LOOP_QOS`: ``/dc/state`` and ``/dc/input``, reliable, volatile, keep-last 1000;
- :data:`RECORDER_QOS`: the designer's readers of the same topics, keep-last 20,000. The
  designer is not in the lockstep loop and its callbacks pause now and then (writing results,
  a collection), so the loop can run ahead of it; the deeper reader history (about 10 s of a
  2 kHz loop) keeps those samples. History depth does not enter QoS matching, so it matches
  the :data:`LOOP_QOS` writers;
- :data:`GAIN_QOS`: ``/dc/gain``, reliable, transient local, depth 1, so a controller that
  starts late (or restarts) gets the latest gain;
- :data:`ROBOT_QOS`: a ros2_control robot's ``JointState`` and its forward_command_controller's
  commands (``dc_bridge``, and the plant with ``interface: ros2_control``): ros2_control's
  broadcaster and forward_command_controller use the system default (reliable, volatile);
  keep last 10 as they do.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
RECORDER_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=20000,
                          reliability=ReliabilityPolicy.RELIABLE,
                          durability=DurabilityPolicy.VOLATILE)
GAIN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
ROBOT_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                       reliability=ReliabilityPolicy.RELIABLE)
