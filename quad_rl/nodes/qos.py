"""QoS of the lockstep loop: reliable and volatile, so no step is dropped and a late joiner
never sees an old step. The loop itself has one step in flight; the depth of 100 is for
observers (recorders, monitors) that fall behind for a moment, which a keep-last writer would
otherwise overwrite before they take them."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=100,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
