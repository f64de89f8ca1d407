"""Benchmark: what a live view costs the loop: the Foxglove viewer (with a WebSocket client
subscribed to every channel it serves) or, with ``--node markers``, the RViz markers node
(with a MarkerArray subscriber in a process of its own, as RViz would be). One graph env over
processes (the simulator and reward node processes of quad-rl train) steps the hover action
with resets; rounds without and with the view's process joined are interleaved, and the
medians of env steps/s are compared, with the CPU time per env step of the loop's processes
(learner, simulator, reward) and of the view (from /proc), which a busy machine does not blur
as it blurs the rates.

    python bench/bench_viewer.py [--node viewer|markers] [--steps 2000] [--rounds 3]
"""

from __future__ import annotations

import argparse
import os
import socket
import statistics
import subprocess
import sys
import threading
import time
from pathlib import Path

import gymnasium
import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parents[1] / 'test'))
from foxglove_client import FoxgloveClient  # noqa: E402

import quad_rl  # noqa: E402,F401
from quad_rl.processes import apply_ros_environment  # noqa: E402
from quad_rl.ros.graph import node_executable, params_args  # noqa: E402

NAMESPACE = '/quad_0'


def cpu_s(pid: int) -> float:
    """User + system CPU time of a process so far, s."""
    fields = Path(f'/proc/{pid}/stat').read_text().rsplit(')', 1)[1].split()
    return (int(fields[11]) + int(fields[12])) / os.sysconf('SC_CLK_TCK')


def steps_per_s(env, steps: int, pids: list[int]) -> tuple[float, float]:
    """(env steps/s, CPU ms per env step of ``pids``) over ``steps`` steps."""
    env.reset(seed=0)
    cpu = sum(cpu_s(p) for p in pids)
    start = time.perf_counter()
    for _ in range(steps):
        _, _, terminated, truncated, _ = env.step(np.zeros(4, np.float32))
        if terminated or truncated:
            env.reset()
    wall = time.perf_counter() - start
    return steps / wall, 1e3 * (sum(cpu_s(p) for p in pids) - cpu) / steps


def start_viewer(env_vars: dict, port: int):
    proc = subprocess.Popen([str(node_executable('viewer'))] + params_args(overrides={
        'namespaces': [NAMESPACE], 'port': port}), env=env_vars,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    deadline = time.monotonic() + 20
    while True:
        try:
            client = FoxgloveClient('127.0.0.1', port)
            break
        except OSError:
            if time.monotonic() > deadline:
                raise
            time.sleep(0.1)
    while len(client.channels) < 5:
        client.next_message()
    client.subscribe(sorted(c['topic'] for c in client.channels.values()))
    received = [0]

    def drain():
        try:
            while True:
                received[0] += client.next_message()[0] == 'data'
        except OSError:
            pass
    threading.Thread(target=drain, daemon=True).start()
    time.sleep(1.0)  # its subscriptions match the graph's publishers
    return proc, client, received


# RViz's stand-in, a process of its own: a MarkerArray subscriber that counts what it gets
# and prints the count when it is asked to stop.
STAND_IN = """
import signal, rclpy
from rclpy.node import Node
from visualization_msgs.msg import MarkerArray
rclpy.init()
node, got = Node('rviz_stand_in'), [0]
node.create_subscription(MarkerArray, '/markers', lambda _: got.__setitem__(0, got[0] + 1), 10)
signal.signal(signal.SIGTERM, lambda *_: rclpy.try_shutdown())
print('ready', flush=True)
try:
    rclpy.spin(node)
except Exception:
    pass
print(got[0], flush=True)
"""


def start_markers(env_vars: dict, port: int):
    """The markers node and RViz's stand-in (``client``), which counts the arrays it gets."""
    proc = subprocess.Popen([str(node_executable('markers'))] + params_args(overrides={
        'namespaces': [NAMESPACE]}), env=env_vars,
        stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL)
    stand_in = subprocess.Popen([sys.executable, '-c', STAND_IN], env=env_vars,
                                stdout=subprocess.PIPE, stderr=subprocess.DEVNULL, text=True)
    assert stand_in.stdout.readline() == 'ready\n'
    received = [0]

    class Client:
        def close(self):
            stand_in.terminate()
            received[0] = int(stand_in.communicate(timeout=10)[0].split()[-1])
    time.sleep(2.0)  # the subscriptions match the graph's publishers and each other
    return proc, Client(), received


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=2000)
    parser.add_argument('--rounds', type=int, default=3)
    parser.add_argument('--node', choices=['viewer', 'markers'], default='viewer',
                        help='the view to join: the Foxglove viewer or the RViz markers node')
    args = parser.parse_args()
    start_view = start_viewer if args.node == 'viewer' else start_markers
    apply_ros_environment()
    env_vars = dict(os.environ)
    env = gymnasium.make('quad_rl/Hover-v0', graph='processes', namespace=NAMESPACE,
                         task={'action_history_steps': 0})
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        port = s.getsockname()[1]
    loop = [os.getpid()] + [p.pid for p in env.unwrapped.peer_processes.values()]
    rates = {'without': [], 'with': []}
    cpu = {'without': [], 'with': [], 'view': []}
    try:
        steps_per_s(env, 500, loop)  # warm-up
        for r in range(args.rounds):
            rate, ms = steps_per_s(env, args.steps, loop)
            rates['without'].append(rate)
            cpu['without'].append(ms)
            proc, client, received = start_view(env_vars, port)
            try:
                viewer_cpu = cpu_s(proc.pid)
                rate, ms = steps_per_s(env, args.steps, loop)
                cpu['view'].append(1e3 * (cpu_s(proc.pid) - viewer_cpu) / args.steps)
            finally:
                client.close()
                proc.terminate()
                proc.wait(timeout=10)
            rates['with'].append(rate)
            cpu['with'].append(ms)
            print(f'round {r + 1}: {rates["without"][-1]:.0f} steps/s without, '
                  f'{rate:.0f} with the {args.node} ({received[0]} messages to the client); '
                  f'CPU per step: loop {cpu["without"][-1]:.2f} / {ms:.2f} ms, view '
                  f'{cpu["view"][-1]:.2f} ms', flush=True)
    finally:
        env.close()
    base = statistics.median(rates['without'])
    for case, values in rates.items():
        median = statistics.median(values)
        print(f'{case}: median {median:.0f} env steps/s (min {min(values):.0f}, max '
              f'{max(values):.0f}), {median / base:.3f} of without; loop CPU '
              f'{statistics.median(cpu[case]):.3f} ms per step')
    print(f'{args.node}: {statistics.median(cpu["view"]):.3f} ms of CPU per env step, '
          f'{statistics.median(cpu["view"]) / statistics.median(cpu["without"]):.3f}'
          ' of the loop\'s')
    return 0


if __name__ == '__main__':
    sys.exit(main())
