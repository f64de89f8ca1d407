"""A rogue publisher for the flood test: ``python rogue_publisher.py NAMESPACE RATE_HZ``
sends bad ``rotor_cmd`` (to the simulator) and ``odom`` (to the reward and disturbance
nodes, and the learner) into a running graph's namespace at RATE_HZ. It prints ``flooding``
once the graph's simulator, reward and disturbance nodes and learner are matched,
``flooded`` once 800 messages are out, and on
SIGINT how many messages it sent and in how many seconds, as JSON.

It listens to the graph's own ``odom`` so that its commands carry the current state's stamp
where that is the sharpest test (a NaN or oversized command the simulator would otherwise
step), and its states a stamp the observers have already seen. The kinds cycle:

* rotor_cmd: a stale stamp (0), a future stamp (+1000 s), NaN speeds at the current stamp,
  wrong joint names at the current stamp, 100 speeds at the current stamp;
* odom: NaN poses at the newest seen stamp, a stale stamp (0), bytes that are no Odometry.
"""

from __future__ import annotations

import json
import signal
import sys
import time

import rclpy
import rclpy.signals
from nav_msgs.msg import Odometry
from rclpy.experimental import EventsExecutor
from rclpy.node import Node
from sensor_msgs.msg import JointState

from quad_rl import cdr
from quad_rl.ros.protocol import LOOP_QOS, ODOM, ROTOR_CMD, decode_state, rotor_encoder

NAN = float('nan')
POSE = [0.0, 0.0, 1.0, 0.0, 0.0, 0.0, 1.0]
TWIST = [0.0] * 6


def main() -> None:
    namespace, rate_hz = sys.argv[1], float(sys.argv[2])
    stopped = []
    signal.signal(signal.SIGINT, lambda *_: stopped.append(True))
    rclpy.init(signal_handler_options=rclpy.signals.SignalHandlerOptions.NO)
    node = Node('rogue', namespace=namespace)
    executor = EventsExecutor()
    executor.add_node(node)
    newest = [0]

    def seen(data) -> None:
        try:
            newest[0] = max(newest[0], decode_state(data)[0])
        except ValueError:
            pass  # one of our own broken states
    node.create_subscription(Odometry, ODOM, seen, LOOP_QOS, raw=True)
    cmd = node.create_publisher(JointState, ROTOR_CMD, LOOP_QOS)
    odom = node.create_publisher(Odometry, ODOM, LOOP_QOS)
    rotors = rotor_encoder()
    wrong = cdr.JointStateEncoder([f'motor_{i}' for i in range(4)], 'velocity', 4)
    big = cdr.JointStateEncoder([f'rotor_{i}' for i in range(100)], 'velocity', 100)
    state = cdr.OdometryEncoder(f'{namespace.strip("/")}/world', 'rogue')
    kinds = [
        (cmd, lambda t: rotors.encode(0, [2000.0] * 4)),
        (cmd, lambda t: rotors.encode(t + 1_000_000_000_000, [2000.0] * 4)),
        (cmd, lambda t: rotors.encode(t, [NAN] * 4)),
        (cmd, lambda t: wrong.encode(t, [2000.0] * 4)),
        (cmd, lambda t: big.encode(t, [2000.0] * 100)),
        (odom, lambda t: state.encode(t, [NAN] * 7, TWIST)),
        (odom, lambda t: state.encode(0, POSE, TWIST)),
        (odom, lambda t: b'\x00\x01\x00\x00rogue'),
    ]
    sent = {'rotor_cmd': 0, 'odom': 0}
    # the simulator; the reward and disturbance nodes, the learner and this node itself
    while cmd.get_subscription_count() < 1 or odom.get_subscription_count() < 4:
        time.sleep(0.01)
    print('flooding', flush=True)
    start = time.monotonic()
    k = 0
    while not stopped:
        now = time.monotonic()
        executor.spin_once(timeout_sec=0)
        due = int((now - start) * rate_hz)
        while k < due:
            pub, make = kinds[k % len(kinds)]
            pub.publish(make(newest[0]))
            sent['rotor_cmd' if pub is cmd else 'odom'] += 1
            k += 1
            if k == 800:  # a hundred of each kind are out
                print('flooded', flush=True)
        time.sleep(0.0005)
    sent['seconds'] = round(time.monotonic() - start, 3)
    print(json.dumps(sent), flush=True)
    node.destroy_node()
    rclpy.shutdown()


if __name__ == '__main__':
    main()
