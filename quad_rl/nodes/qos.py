"""QoS of the lockstep loop: reliable and volatile, so no step is dropped and a late joiner
never sees an old step; depth 10 leaves room for a few steps in flight."""

from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy

LOOP_QOS = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=10,
                      reliability=ReliabilityPolicy.RELIABLE,
                      durability=DurabilityPolicy.VOLATILE)
