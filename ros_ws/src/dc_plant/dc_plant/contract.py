"""
The QoS of the loop's topics (DESIGN.md section 3), defined once for every node and tool.

- ``LOOP_QOS``: ``/dc/state`` and ``/dc/input``: reliable, volatile, keep-last 1000;
- ``GAIN_QOS``: ``/dc/gain``: reliable, TRANSIENT_LOCAL, depth 1, so a restarted controller
  gets the latest gain.
"""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1000,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
GAIN_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=1,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.TRANSIENT_LOCAL)
