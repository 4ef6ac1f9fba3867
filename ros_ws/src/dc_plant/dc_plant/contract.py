"""
The QoS of the loop's topics (DESIGN.md section 3), defined once for every node and tool.

- ``LOOP_QOS``: ``/dc/state`` and ``/dc/input``: reliable, volatile, keep-last 1000;
- ``RECORDER_QOS``: the same with a reader history of 20,000 samples, for the designer's
  subscriptions. The designer is not in the lockstep loop, so at full speed a pause of its
  Python callbacks (a redesign's results written, a collection) lets the loop run ahead;
  with 1000 samples of history the oldest were overwritten in the reader and lost (measured:
  up to 562 of 6000 pairs in 1 of 9 runs of the live-loop test on an idle machine). A deeper
  reader history is compatible with the contract's writers (depth is not part of QoS
  matching) and holds about 10 s of a 2 kHz loop;
- ``GAIN_QOS``: ``/dc/gain``: reliable, TRANSIENT_LOCAL, depth 1, so a restarted controller
  gets the latest gain.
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
