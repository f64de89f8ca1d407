"""One running graph of node processes, all on sim time, as a user pokes at it: parameters set
over each node's set_parameters service (what ``ros2 param set`` calls) -- an accepted change
applies as documented (simulator: next reset, controller: next episode, disturbance: next
reset), a refused one comes back with a reason naming it and changes nothing, no node dies --
and a recorder that joins late, which says what it missed."""

from __future__ import annotations

import json
import math
import re
import threading
import uuid

import pytest

pytest.importorskip('rclpy')

from geometry_msgs.msg import WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.srv import DescribeParameters, GetParameters, SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import parameter_value_to_python  # noqa: E402
from std_msgs.msg import String  # noqa: E402

from quad_rl.processes import node_processes  # noqa: E402
from quad_rl.ros.graph import node_executable, params_args  # noqa: E402
from quad_rl.ros.protocol import LOOP_SUB_QOS, parameter  # noqa: E402
from waits import recorded_counts, wait_for  # noqa: E402

# Every node on sim time: their timers (waiting for peers, flushing the bag) are wall time
# all the same, so the graph starts before /clock does.
NODES = {name: dict(values, use_sim_time=True) for name, values in {
    'simulator': {'world_frame': 'map'},
    'disturbance': {},
    'reward': {'mode': 'mean_pid'},
    'recorder': {},
    'controller': {'episodes': 0, 'episode_steps': 30, 'reset_disturbance': True,
                   'reset_reward': True},
}.items()}


class Graph:
    """The node processes of NODES in one namespace, and a probe node spun in a thread that
    sees odom, the episode records and the wrench."""

    def __init__(self, domain, log_dir):
        env, context = domain
        self.ns = f'/p{uuid.uuid4().hex[:10]}'
        self.log_dir = log_dir
        recorder = dict(NODES['recorder'], namespaces=f"['{self.ns}']",
                        out_dir=str(log_dir / 'bags'))
        overrides = dict(NODES, recorder=recorder)
        self.commands = [[str(node_executable(name))]
                         + params_args(overrides=values, namespace=self.ns)
                         for name, values in overrides.items()]
        self.env = env
        self.node = Node('probe', context=context, namespace=self.ns)
        self.odom: list[Odometry] = []
        self.episodes: list[dict] = []
        self.wrench: list[WrenchStamped] = []
        # The loop's deep history: the controller flies as fast as it can, and an observer
        # whose thread falls 100 states behind (depth 100, a loaded machine) lost the states
        # of a whole episode that x_after then looked for.
        self.node.create_subscription(Odometry, 'odom', self.odom.append, LOOP_SUB_QOS)
        self.node.create_subscription(
            String, 'episode', lambda m: self.episodes.append(json.loads(m.data)),
            LOOP_SUB_QOS)
        self.node.create_subscription(WrenchStamped, 'disturbance/wrench', self.wrench.append,
                                      LOOP_SUB_QOS)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self._spinning = threading.Thread(target=self.executor.spin, daemon=True)
        self._spinning.start()

    def call(self, node: str, service: str, srv_type, request, timeout_s: float = 10.0):
        client = self.node.create_client(srv_type, f'{self.ns}/{node}/{service}')
        try:
            assert client.wait_for_service(timeout_sec=timeout_s), f'{node}: no {service}'
            future = client.call_async(request)
            wait_for(future.done, timeout_s, f'{node} answers {service}')
            return future.result()
        finally:
            self.node.destroy_client(client)

    def set(self, node: str, name: str, value):
        return self.call(node, 'set_parameters', SetParameters, SetParameters.Request(
            parameters=[parameter(name, value)])).results[0]

    def get(self, node: str, name: str):
        values = self.call(node, 'get_parameters', GetParameters,
                           GetParameters.Request(names=[name])).values
        value = parameter_value_to_python(values[0])
        return value if isinstance(value, (bool, int, float, str)) else list(value)

    def log(self, name: str) -> str:
        return (self.log_dir / name).read_text(errors='replace')

    def close(self) -> None:
        self.executor.shutdown()
        self._spinning.join(timeout=5)
        self.node.destroy_node()


@pytest.fixture(scope='module')
def graph(domain, tmp_path_factory):
    log_dir = tmp_path_factory.mktemp('runtime_params')
    g = Graph(domain, log_dir)
    with node_processes(g.commands, g.env, log_dir) as procs:
        g.procs = dict(zip(NODES, procs))
        try:
            wait_for(lambda: len(g.episodes) >= 2, 60, 'the controller flies episodes',
                     lambda: g.log('controller.log'))
            yield g
        finally:
            g.close()


def x_after(graph, episodes: int) -> float:
    """The largest |x| flown in the ``episodes`` episodes that start after the next reset."""
    first = len(graph.episodes) + 1  # the one in flight may have started before the change
    wait_for(lambda: len(graph.episodes) > first + episodes, 20, f'{episodes} more episodes')
    start, end = (graph.episodes[i]['start_stamp_ns'] for i in (first, first + episodes))

    def stamp(m) -> int:
        return m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
    # odom is a topic of its own: its states may come after the next episode record.
    wait_for(lambda: graph.odom and stamp(graph.odom[-1]) >= end, 10, 'their states')
    return max(abs(m.pose.pose.position.x) for m in list(graph.odom)
               if start <= stamp(m) < end)


# (node, parameter, value, words the refusal's reason must hold)
REFUSED = [
    ('simulator', 'mass_kg', -0.027, ['mass_kg', '-0.027', '> 0']),
    ('simulator', 'ctrl_freq_hz', 7, ['pyb_freq_hz', 'ctrl_freq_hz']),
    ('simulator', 'initial_position_m', 'high', ['initial_position_m', 'high']),
    ('simulator', 'wait_for_disturbance', True, ['read-only', 'wait_for_disturbance']),
    ('simulator', 'world_frame', 'odom', ['read-only', 'world_frame']),
    ('simulator', 'kd_xy', -1.0, ['kd_xy', 'range']),  # by its descriptor's range
    ('simulator', 'mas_kg', 0.03, ['undeclared']),  # rclpy's reason, which omits the name
    ('controller', 'kp_force', [0.4, -1.0, 1.25], ['kp_force', '>= 0']),
    ('controller', 'episode_steps', 10, ['read-only', 'episode_steps']),
    ('disturbance', 'models', 'sine', ['models', 'sine']),
    ('disturbance', 'seed', -1, ['seed', '-1']),
    ('reward', 'mode', 'env', ['read-only', 'mode']),
    ('recorder', 'out_dir', '/tmp', ['read-only', 'out_dir']),
]


@pytest.mark.parametrize('node, name, value, words', REFUSED,
                         ids=[f'{n}.{p}' for n, p, *_ in REFUSED])
def test_a_refused_change_says_why_and_changes_nothing(graph, node, name, value, words):
    before = None if name == 'mas_kg' else graph.get(node, name)
    result = graph.set(node, name, value)
    assert not result.successful
    missing = [w for w in words if w not in result.reason]
    assert not missing, f'{missing} not in {result.reason!r}'
    if before is not None:
        assert graph.get(node, name) == before
    assert graph.procs[node].poll() is None, graph.log(f'{node}.log')


# (node, parameter, read-only, range) as the describe service (ros2 param describe) shows them
DESCRIBED = [
    ('simulator', 'kd_xy', False, (0.0, math.inf)),
    ('simulator', 'mass_kg', False, None),
    ('simulator', 'wait_for_disturbance', True, None),
    ('controller', 'episode_steps', True, (1, 2**63 - 1)),
    ('controller', 'kp_force', False, None),
    ('reward', 'single_pid_index', True, (0, 4)),
    ('recorder', 'qos_depth', True, (1, 2**63 - 1)),
]


@pytest.mark.parametrize('node, name, read_only, bounds', DESCRIBED,
                         ids=[f'{n}.{p}' for n, p, *_ in DESCRIBED])
def test_the_describe_service_shows_description_read_only_and_range(graph, node, name,
                                                                    read_only, bounds):
    descriptor, = graph.call(node, 'describe_parameters', DescribeParameters,
                             DescribeParameters.Request(names=[name])).descriptors
    ranges = list(descriptor.integer_range) + list(descriptor.floating_point_range)
    assert descriptor.name == name and descriptor.description
    assert descriptor.read_only == read_only
    assert [(r.from_value, r.to_value) for r in ranges] == ([bounds] if bounds else [])


def test_the_probe_keeps_every_state_while_its_thread_is_held_up(graph):
    # A busy machine, forced: the probe's one executor thread sleeps in a callback for 1 s
    # while the controller flies on (hundreds of states a second); every state of that
    # second is still taken after it, one control period after the one before.
    import time
    held = threading.Event()

    def hold(_) -> None:
        if not held.is_set():
            time.sleep(1.0)
            held.set()
    before = len(graph.odom)
    # Left subscribed (it holds only once): destroying a subscription while the probe's
    # executor spins in its thread once left that executor dead (a loaded fresh clone).
    graph.node.create_subscription(String, 'episode', hold, LOOP_SUB_QOS)
    wait_for(held.is_set, 20, 'the probe held up by a callback')
    wait_for(lambda: len(graph.odom) > before + 400, 20, 'the states after the hold')
    stamps = [m.header.stamp.sec * 10**9 + m.header.stamp.nanosec
              for m in list(graph.odom)[before:]]
    steps = [b - a for a, b in zip(stamps, stamps[1:])]  # whole ns: 33 333 333 or ...334
    assert max(steps) - min(steps) <= 1, sorted(set(steps))[-3:]


def test_accepted_changes_apply_as_documented_and_no_node_dies(graph):
    # simulator: the next reset starts at the new initial position.
    assert graph.set('simulator', 'initial_position_m', [0.0, 0.0, 0.5]).successful
    done = len(graph.episodes)
    wait_for(lambda: any(e['position_m'] == [0.0, 0.0, 0.5] for e in graph.episodes[done:]),
             20, 'an episode from the new initial position', lambda: graph.episodes[-1])
    assert 'parameters changed: initial_position_m=[0.0, 0.0, 0.5]' in graph.log(
        'simulator.log')
    # controller: the PID flies to the new target from the next episode (x stays ~0 before).
    assert x_after(graph, 1) < 1e-3
    assert graph.set('controller', 'target_position_m', [0.5, 0.0, 0.5]).successful
    assert x_after(graph, 1) > 0.02
    # disturbance: Dryden drives the wind only; a sine force on x from the next reset.
    assert not any(m.wrench.force.x for m in list(graph.wrench))
    assert graph.set('disturbance', 'models', ['sine']).successful
    wait_for(lambda: any(m.wrench.force.x for m in list(graph.wrench)), 20,
             'a force from the new model')
    # rclpy's own parameter, on every node; none has died.
    for node, proc in graph.procs.items():
        assert graph.set(node, 'use_sim_time', False).successful, node
        assert proc.poll() is None, graph.log(f'{node}.log')
    flown = len(graph.odom)
    wait_for(lambda: len(graph.odom) > flown + 30, 10, 'the graph still flies')


def test_odom_and_wrench_are_in_the_world_frame_given_and_the_namespace_s_body_frame(graph):
    assert {(m.header.frame_id, m.child_frame_id) for m in list(graph.odom)} == {
        ('map', f'{graph.ns[1:]}/base_link')}
    assert {m.header.frame_id for m in list(graph.wrench)} == {'map'}  # the disturbance's


def test_a_recorder_that_joins_late_says_what_it_missed(graph, tmp_path, capsys):
    from quad_rl.bags.reader import Bag
    from quad_rl.cli import main
    wait_for(lambda: len(graph.episodes) >= 3, 20, 'three episodes before the recorder')
    cmd = [str(node_executable('recorder'))] + params_args(overrides={
        'namespaces': f"['{graph.ns}']", 'out_dir': str(tmp_path), 'name': 'late',
        'flush_period_s': 0.2})
    with node_processes([cmd], graph.env, tmp_path):
        wait_for(lambda: recorded_counts(tmp_path / 'late')[f'{graph.ns}/odom'] > 60, 30,
                 'the late recorder records', lambda: (tmp_path / 'recorder.log').read_text())
    with Bag(tmp_path / 'late') as bag:
        episodes = bag.episodes()
        first = episodes[0]['episode']
        missed = bag.missed()[graph.ns]
        counts = {c.topic: (c.msgtype, c.msgcount) for c in bag.connections}
    assert first >= 3 and missed['episodes'] == list(range(first))
    assert missed['states_missing'] == 0  # it joined late, and lost nothing after that
    line = (f'not in the bag: {graph.ns}: the start of episode(s) 0..{first - 1} was not '
            'recorded')
    assert line in (tmp_path / 'recorder.log').read_text()
    assert main(['report', str(tmp_path / 'late'), '--out', str(tmp_path / 'report'),
                 '--episode-figures', '0']) == 0
    assert f'quad-rl report: warning: {line}' in capsys.readouterr().err
    assert line.partition(': ')[2] in (tmp_path / 'report' / 'summary.md').read_text()
    # quad-rl info, as ros2 bag info: every topic with its type and count, the episodes.
    assert main(['info', str(tmp_path / 'late')]) == 0
    info = capsys.readouterr().out
    assert f'Not in the bag:    {line.partition(": ")[2]}' in info
    assert f'Episodes:          {len(episodes)}' in info
    for topic, (msgtype, count) in counts.items():
        assert re.search(rf'^  {re.escape(topic)} +{msgtype}  {count}$', info, re.M), topic
    assert f'{graph.ns} episode {first}: ' in info


def test_no_node_overwrites_an_attribute_of_rclpy_node(rclpy_context):
    """The cause of ``ros2 param set`` killing the simulator: ``self._clock = Clock()`` had
    replaced rclpy's Node._clock, which rclpy uses for every accepted parameter change."""
    import ast
    from pathlib import Path

    import quad_rl.ros

    bare = Node('bare', context=rclpy_context)
    taken = set(vars(bare)) | set(dir(Node))
    bare.destroy_node()
    clashes = []
    for path in sorted(Path(quad_rl.ros.__file__).parent.rglob('*.py')):
        for cls in ast.walk(ast.parse(path.read_text())):
            if not (isinstance(cls, ast.ClassDef)
                    and any(getattr(b, 'id', None) == 'Node' for b in cls.bases)):
                continue
            for node in ast.walk(cls):
                targets = (node.targets if isinstance(node, ast.Assign)
                           else [node.target] if isinstance(node, ast.AnnAssign) else [])
                for t in (e for target in targets for e in ast.walk(target)):
                    if (isinstance(t, ast.Attribute) and getattr(t.value, 'id', '') == 'self'
                            and t.attr in taken):
                        clashes.append(f'{path.name}: {cls.name}.{t.attr}')
    assert not clashes
