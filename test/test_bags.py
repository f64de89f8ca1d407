"""Bags: the writer and reader (ROS-free), the recorder over a real graph, replay round trips,
kill -9 and signal shutdown, and one-line errors for bags that are not bags."""

from __future__ import annotations

import json
import os
import signal
import subprocess
import time
from collections import defaultdict
from pathlib import Path

import pytest
import rclpy

from quad_rl.bags.reader import Bag
from quad_rl.bags.repair import reindex
from quad_rl.bags.topics import LOOP_TOPICS, BagError, typestore
from quad_rl.bags.writer import BagWriter
from quad_rl.ros.recording import recording
from quad_rl.processes import node_processes
from quad_rl.ros.graph import node_executable, params_args
from quad_rl.ros.nodes.recorder import wait_for_recorder
from waits import recorded_counts, wait_for

EPISODES, STEPS = 2, 30


def joint_state_cdr(stamp_ns: int) -> bytes:
    store = typestore()
    JointState = store.types['sensor_msgs/msg/JointState']
    Header = store.types['std_msgs/msg/Header']
    Time = store.types['builtin_interfaces/msg/Time']
    import numpy as np
    msg = JointState(header=Header(stamp=Time(sec=stamp_ns // 10**9, nanosec=stamp_ns % 10**9),
                                   frame_id=''),
                     name=['rotor_0'], position=np.array([float(stamp_ns)]),
                     velocity=np.zeros(0), effort=np.zeros(0))
    return bytes(store.serialize_cdr(msg, 'sensor_msgs/msg/JointState'))


def mcap_messages(folder: Path) -> dict[str, list[bytes]]:
    """Every message of every file, decoded by mcap_ros2 (the oracle), raw bytes per topic."""
    from mcap_ros2.decoder import DecoderFactory
    from mcap.reader import make_reader
    out = defaultdict(list)
    for path in sorted(folder.glob('*.mcap')):
        with open(path, 'rb') as f:
            reader = make_reader(f, decoder_factories=[DecoderFactory()])
            for schema, channel, message, decoded in reader.iter_decoded_messages():
                assert schema.encoding == 'ros2msg' and channel.message_encoding == 'cdr'
                assert decoded is not None
                out[channel.topic].append(message.data)
    return out


def bag_messages(folder: Path) -> dict[str, list[bytes]]:
    out = defaultdict(list)
    with Bag(folder) as bag:
        for topic, msgtype, _, data in bag.messages():
            bag.decode(data, msgtype)
            out[topic].append(bytes(data))
    return out


# -- ROS-free ---------------------------------------------------------------------------

@pytest.mark.parametrize('compression', ['none', 'zstd'])
def test_writer_bag_reads_back_in_rosbags_and_mcap(tmp_path, compression):
    path = tmp_path / 'bag'
    with BagWriter(path, compression, split_size_bytes=4000, chunk_bytes=1000) as writer:
        writer.add_topic('/odom_like', 'sensor_msgs/msg/JointState')
        for i in range(200):
            writer.write('/odom_like', i * 1000, joint_state_cdr(i * 1000))
    files = sorted(path.glob('*.mcap'))
    assert len(files) > 1 and files[0].name == 'bag_0.mcap'  # split by size
    with Bag(path) as bag:
        assert bag.reader.message_count == 200
        (conn,) = bag.connections
        assert conn.msgdef.data.startswith('std_msgs/Header header')
        assert 'MSG: builtin_interfaces/Time' in conn.msgdef.data  # full definition
        assert conn.digest == typestore().hash_rihs01('sensor_msgs/msg/JointState')
    assert mcap_messages(path) == bag_messages(path)


def test_a_bag_cut_mid_chunk_reindexes_up_to_the_last_complete_chunk(tmp_path):
    path = tmp_path / 'bag'
    writer = BagWriter(path, 'zstd', chunk_bytes=2000)
    writer.add_topic('/x', 'sensor_msgs/msg/JointState')
    for i in range(100):
        writer.write('/x', i, joint_state_cdr(i))
    writer.flush()
    complete = sum(writer.counts.values())
    for i in range(100, 110):  # in the open chunk: lost
        writer.write('/x', i, joint_state_cdr(i))
    (mcap_file,) = path.glob('*.mcap')
    data = mcap_file.read_bytes()
    crashed = tmp_path / 'crashed'
    crashed.mkdir()
    (crashed / mcap_file.name).write_bytes(data + b'\x06\xff\x00')  # a cut record too
    assert reindex(crashed) == complete
    assert bag_messages(crashed)['/x'] == [joint_state_cdr(i) for i in range(complete)]
    assert len(mcap_messages(crashed)['/x']) == complete


@pytest.mark.parametrize('kind', ['empty', 'foreign', 'truncated', 'missing', 'no-metadata'])
@pytest.mark.parametrize('command', ['report', 'replay', 'info'])
def test_a_bad_bag_is_a_one_line_error_with_status_2(tmp_path, ros_env, kind, command):
    folder = tmp_path / 'bag'
    if kind == 'truncated':
        with BagWriter(folder, 'none') as writer:
            writer.add_topic('/odom', 'sensor_msgs/msg/JointState')
            for i in range(50):
                writer.write('/odom', i, joint_state_cdr(i))
        (f,) = folder.glob('*.mcap')
        f.write_bytes(f.read_bytes()[:f.stat().st_size // 2])
    elif kind != 'missing':
        folder.mkdir()
        if kind == 'empty':
            (folder / 'metadata.yaml').write_text('')
        elif kind == 'foreign':
            (folder / 'metadata.yaml').write_text('hello: [world\n')
            (folder / 'bag_0.mcap').write_bytes(b'not an mcap file at all')
    proc = subprocess.run([str(node_executable('quad-rl')), command, str(folder)],
                          env=ros_env, capture_output=True, text=True, timeout=60)
    lines = proc.stderr.strip().splitlines()
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and 'Traceback' not in proc.stderr, proc.stderr
    assert str(folder) in lines[0]


def flight_bag(path: Path, with_reward: bool, states: int = 30) -> Path:
    """A bag of /q's odom and rotor_speed (a PID flight) and, ``with_reward``, its reward."""
    import numpy as np
    from quad_rl.control.reward import NUM_EVALUATORS
    store = typestore()
    T = store.types
    names = (['reward', 'env_reward'] + [f'q_{i}' for i in range(NUM_EVALUATORS)]
             + [f'weight_{i}' for i in range(NUM_EVALUATORS)])

    def header(k):
        ns = k * 10**9 // 30
        return T['std_msgs/msg/Header'](stamp=T['builtin_interfaces/msg/Time'](
            sec=ns // 10**9, nanosec=ns % 10**9), frame_id='world'), ns

    def joints(k, labels, position, velocity):
        return T['sensor_msgs/msg/JointState'](
            header=header(k)[0], name=labels, position=np.array(position, float),
            velocity=np.array(velocity, float), effort=np.zeros(0))
    topics = {'/q/odom': 'nav_msgs/msg/Odometry', '/q/rotor_speed': 'sensor_msgs/msg/JointState'}
    if with_reward:
        topics['/q/reward'] = 'sensor_msgs/msg/JointState'
    with BagWriter(path) as writer:
        for topic, msgtype in topics.items():
            writer.add_topic(topic, msgtype)
        for k in range(states):
            head, ns = header(k)
            odom = T['nav_msgs/msg/Odometry'](
                header=head, child_frame_id='q/base_link',
                pose=T['geometry_msgs/msg/PoseWithCovariance'](
                    pose=T['geometry_msgs/msg/Pose'](
                        position=T['geometry_msgs/msg/Point'](x=0.0, y=0.0, z=k / states),
                        orientation=T['geometry_msgs/msg/Quaternion'](x=0, y=0, z=0, w=1)),
                    covariance=np.zeros(36)),
                twist=T['geometry_msgs/msg/TwistWithCovariance'](
                    twist=T['geometry_msgs/msg/Twist'](
                        linear=T['geometry_msgs/msg/Vector3'](x=0, y=0, z=0),
                        angular=T['geometry_msgs/msg/Vector3'](x=0, y=0, z=0)),
                    covariance=np.zeros(36)))
            messages = {'/q/odom': odom, '/q/rotor_speed': joints(
                k, [f'rotor_{i}' for i in range(4)], [], [2000.0] * 4),
                '/q/reward': joints(k, names, [1.0 - k / states] * len(names), [])}
            for topic, msgtype in topics.items():
                writer.write(topic, ns, bytes(store.serialize_cdr(messages[topic], msgtype)))
    return path


@pytest.mark.parametrize('with_reward', [False, True], ids=['pid', 'rewarded'])
def test_a_bag_without_reward_gets_no_reward_panels(tmp_path, with_reward):
    import matplotlib.pyplot as plt
    from quad_rl.analysis.report import (NO_REWARD, episode_figure, load, overview_figure,
                                         write_report)
    bag = flight_bag(tmp_path / 'bag', with_reward)
    with Bag(bag) as b:
        graphs = load(b)
    window = {'namespace': '/q', 'episode': 'all', 'start_ns': 0, 'stop_ns': None}
    for fig in (episode_figure(graphs['/q'], window), overview_figure(graphs, [window])):
        titles = [ax.get_title() for ax in fig.axes if ax.axison]
        notes = [t.get_text() for ax in fig.axes for t in ax.texts]
        plt.close(fig)
        assert any('distance' in t for t in titles) and any('rotor' in t for t in titles)
        assert any('reward' in t for t in titles) == with_reward, titles
        assert (notes == [NO_REWARD]) != with_reward, notes
    write_report(bag, tmp_path / 'report')
    assert ('No reward in this bag' in (tmp_path / 'report' / 'summary.md').read_text()
            ) != with_reward


# -- over the ROS graph -----------------------------------------------------------------

def _graph_commands(ns: str, episodes: int, steps: int) -> tuple[list, list]:
    peers = [[str(node_executable('simulator'))] + params_args(
                 overrides={'wait_for_disturbance': True}, namespace=ns),
             [str(node_executable('disturbance'))] + params_args(namespace=ns),
             [str(node_executable('reward'))] + params_args(
                 overrides={'mode': 'frozen'}, namespace=ns)]
    ctrl = [str(node_executable('controller'))] + params_args(
        overrides={'episodes': episodes, 'episode_steps': steps, 'reset_reward': True,
                   'reset_disturbance': True, 'seed': 3, 'peer_timeout_s': 60.0,
                   'command_subscribers': 2},
        namespace=ns)
    return peers, ctrl


PEER_TOPICS = ('odom', 'rotor_speed', 'episode', 'reward', 'reward/description',
               'disturbance/wrench', 'disturbance/wind')


def fly_recorded(env, ns, out_dir: Path, log_dir: Path, episodes=EPISODES,
                 steps=STEPS) -> Path:
    """Record the PID controller flying against simulator, disturbance and reward."""
    peers, ctrl = _graph_commands(ns, episodes, steps)
    with recording([ns], out_dir, name='graph', env=env, log_dir=log_dir) as bag:
        with node_processes(peers, env, log_dir):
            # The controller only once the recorder has every publisher of the peers: a
            # recorder that matches late misses what came before, as ros2 bag does.
            context = rclpy.Context()
            rclpy.init(context=context)
            try:
                wait_for_recorder([f'{ns}/{t}' for t in PEER_TOPICS], context)
            finally:
                rclpy.try_shutdown(context=context)
            proc = subprocess.run(ctrl, env=env, stdout=subprocess.DEVNULL,
                                  stderr=subprocess.PIPE, text=True, timeout=90)
            assert proc.returncode == 0, proc.stderr
            # The last state's messages may still be on their way to the recorder; the last
            # command may never come (see the test below).
            expected = expected_counts(ns, episodes, steps)
            expected[f'{ns}/rotor_cmd'] -= 1
            wait_until_recorded(bag, expected, 'the flight')
    return bag


def wait_until_recorded(bag: Path, expected: dict[str, int], what: str) -> None:
    """Until the recorder has flushed at least ``expected`` messages of each topic to ``bag``,
    so stopping it loses none of them."""
    wait_for(lambda: all(recorded_counts(bag)[t] >= n for t, n in expected.items()), 60,
             f'the recorder did not write every message of {what}',
             lambda: f'have {dict(recorded_counts(bag))}, want {expected}')


def expected_counts(ns: str, episodes: int, steps: int) -> dict[str, int]:
    states = episodes * (steps + 1)
    return {f'{ns}/{t}': n for t, n in (
        ('odom', states), ('rotor_speed', states), ('reward', states),
        ('disturbance/wrench', states), ('disturbance/wind', states),
        ('rotor_cmd', episodes * steps), ('episode', episodes),
        ('reward/description', episodes + 1))}


@pytest.mark.slow
def test_graph_bag_decodes_everywhere_counts_match_and_replay_round_trips(
        ros_env, ros_namespace, tmp_path):
    bag = fly_recorded(ros_env, ros_namespace, tmp_path / 'bags', tmp_path / 'logs')
    counts = {t: len(v) for t, v in mcap_messages(bag).items()}
    expected = expected_counts(ros_namespace, EPISODES, STEPS)
    # The controller exits right after its last command; a sample that DDS still had to
    # repair then never reaches the recorder (known limit, see the report of issue 6).
    cmd = f'{ros_namespace}/rotor_cmd'
    assert expected[cmd] - 1 <= counts.pop(cmd) <= expected.pop(cmd)
    assert counts == expected
    counts[cmd] = len(mcap_messages(bag)[cmd])
    first = bag_messages(bag)
    assert {t: len(v) for t, v in first.items()} == counts
    with Bag(bag) as b:
        episodes = b.episodes()
        for c in b.connections:
            assert c.msgtype == LOOP_TOPICS[c.topic[len(ros_namespace) + 1:]]
            if not c.topic.endswith('rotor_cmd'):  # see the recorder log's warning
                assert c.ext.offered_qos_profiles  # the publishers' QoS
            if 'Header' in c.msgdef.data:
                assert 'MSG: builtin_interfaces/Time' in c.msgdef.data
    assert [(e['episode'], e['states'], e['outcome']) for e in episodes] == [
        (0, STEPS + 1, 'ended'), (1, STEPS + 1, 'ended')]

    # Replay into a second recorder: same payload bytes in the same order on every topic.
    with recording([ros_namespace], tmp_path / 'bags', name='again', env=ros_env,
                   log_dir=tmp_path / 'logs2') as again:
        proc = subprocess.run([str(node_executable('replay')), str(bag), '--max-speed'],
                              env=ros_env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        wait_until_recorded(again, counts, 'the replay')
    assert bag_messages(again) == first

    # One episode alone.
    with recording([ros_namespace], tmp_path / 'bags', name='one', env=ros_env) as one:
        proc = subprocess.run([str(node_executable('quad-rl')), 'replay', str(bag),
                               '--episode', '1', '--rate', '20'],
                              env=ros_env, capture_output=True, text=True, timeout=60)
        assert proc.returncode == 0, proc.stderr
        wait_until_recorded(one, {f'{ros_namespace}/odom': STEPS + 1}, 'episode 1')
    odom = bag_messages(one)[f'{ros_namespace}/odom']
    assert odom == first[f'{ros_namespace}/odom'][STEPS + 1:]

    out = tmp_path / 'report'
    proc = subprocess.run([str(node_executable('quad-rl')), 'report', str(bag), '--out',
                           str(out)], env=ros_env, capture_output=True, text=True, timeout=120)
    assert proc.returncode == 0, proc.stderr
    ns = ros_namespace.strip('/')
    assert {'summary.csv', 'summary.md', 'overview.png', f'episode_{ns}_0.png',
            f'episode_{ns}_1.png'} <= {p.name for p in out.iterdir()}
    assert (out / 'summary.md').read_text().count('| ') > 3


def test_the_replay_answers_its_parameter_services_while_it_replays(
        rclpy_context, ros_env, tmp_path):
    from rcl_interfaces.srv import GetParameters
    from rclpy.executors import SingleThreadedExecutor
    from rclpy.node import Node
    from rclpy.parameter import parameter_value_to_python
    bag = flight_bag(tmp_path / 'bag', with_reward=False, states=60)  # 2 s of bag time
    # At a tenth of real time the replay lasts 20 s, longer than discovery takes under load;
    # it is interrupted once it has answered.
    proc = subprocess.Popen([str(node_executable('replay')), str(bag), '--wait-s', '0',
                             '--rate', '0.1', '--ros-args', '-p', 'use_sim_time:=true'],
                            env=ros_env, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE,
                            text=True)
    node = Node('asker', context=rclpy_context)
    try:
        client = node.create_client(GetParameters, '/replay/get_parameters')
        wait_for(lambda: client.service_is_ready() or proc.poll() is not None, 15,
                 'the replay offers its parameter services')
        future = client.call_async(GetParameters.Request(names=['use_sim_time']))
        executor = SingleThreadedExecutor(context=rclpy_context)
        executor.add_node(node)
        executor.spin_until_future_complete(future, timeout_sec=4.0)
        executor.shutdown()
        assert proc.poll() is None, 'the replay ended before it was asked'
        assert future.done(), 'no answer during the replay'
        assert parameter_value_to_python(future.result().values[0]) is True
    finally:
        node.destroy_node()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130, err
    assert 'Traceback' not in err, err


@pytest.mark.parametrize('after_s', [0.0, 0.05, 0.2])
def test_an_interrupted_replay_ends_quietly_at_any_moment_of_its_start(
        rclpy_context, ros_env, tmp_path, after_s):
    # rclpy's SIGINT handler shuts the context down at once: the replay, interrupted while it
    # makes its publishers or spins, must still end 130 with no traceback from either thread.
    from rcl_interfaces.srv import GetParameters
    from rclpy.node import Node
    bag = flight_bag(tmp_path / 'bag', with_reward=False, states=60)
    proc = subprocess.Popen([str(node_executable('replay')), str(bag), '--wait-s', '0',
                             '--rate', '0.1'], env=ros_env, stdout=subprocess.DEVNULL,
                            stderr=subprocess.PIPE, text=True)
    node = Node('asker', context=rclpy_context)
    try:
        client = node.create_client(GetParameters, '/replay/get_parameters')
        wait_for(lambda: client.service_is_ready() or proc.poll() is not None, 15,
                 'the replay offers its parameter services')
        time.sleep(after_s)
    finally:
        node.destroy_node()
        proc.send_signal(signal.SIGINT)
        _, err = proc.communicate(timeout=30)
    assert proc.returncode == 130 and 'Traceback' not in err, err


@pytest.mark.slow
def test_kill_9_leaves_every_message_up_to_the_last_chunk(ros_env, ros_namespace, tmp_path):
    from mcap.exceptions import EndOfFile
    from mcap.records import Message
    from mcap.stream_reader import StreamReader
    peers, ctrl = _graph_commands(ros_namespace, 1, 600)
    cmd = [str(node_executable('recorder'))] + params_args(overrides={
        'namespaces': f'["{ros_namespace}"]', 'out_dir': str(tmp_path), 'name': 'killed',
        'flush_period_s': 0.2})
    bag = tmp_path / 'killed'
    with node_processes([cmd], ros_env, tmp_path / 'logs') as (rec,):
        wait_for(lambda: (bag / 'killed_0.mcap').exists() or rec.poll() is not None, 30,
                 'the recorder did not create its bag')
        assert rec.poll() is None, f'the recorder exited: see {tmp_path / "logs"}'
        with node_processes(peers + [ctrl], ros_env, tmp_path / 'logs'):
            wait_for(lambda: (bag / 'killed_0.mcap').stat().st_size >= 60_000, 60,
                     'the recorder did not flush 60 kB of the flight',
                     lambda: f'{(bag / "killed_0.mcap").stat().st_size} bytes')
            os.kill(rec.pid, signal.SIGKILL)
            rec.wait()
    assert not (bag / 'metadata.yaml').exists()
    # The oracle: mcap's stream reader, which yields the messages of each complete chunk
    # and stops at the cut one.
    chunked = 0
    with open(bag / 'killed_0.mcap', 'rb') as f:
        with pytest.raises(EndOfFile):
            for record in StreamReader(f).records:
                chunked += isinstance(record, Message)
    assert chunked > 100
    recovered = bag_messages(bag)  # the reader reindexes the folder
    assert sum(len(v) for v in recovered.values()) == chunked
    assert (bag / 'metadata.yaml').exists()
    assert sum(len(v) for v in mcap_messages(bag).values()) == chunked


@pytest.mark.parametrize('sig', [signal.SIGINT, signal.SIGTERM], ids=['SIGINT', 'SIGTERM'])
def test_a_signal_finalizes_the_bag_with_a_complete_index(rclpy_context, ros_env,
                                                          ros_namespace, tmp_path, sig):
    from rclpy.node import Node
    from sensor_msgs.msg import JointState

    from quad_rl.ros.protocol import rotor_message, ticks_to_stamp
    from quad_rl.ros.protocol import LOOP_QOS
    from quad_rl.ros.runtime import wait_until
    cmd = [str(node_executable('recorder'))] + params_args(overrides={
        'namespaces': f'["{ros_namespace}"]', 'out_dir': str(tmp_path), 'name': 'sig',
        'flush_period_s': 0.1}, namespace=None)
    node = Node('pub', context=rclpy_context, namespace=ros_namespace)
    pub = node.create_publisher(JointState, 'rotor_speed', LOOP_QOS)
    rec = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.DEVNULL,
                           stderr=subprocess.PIPE, text=True)
    try:
        assert wait_until(lambda: pub.get_subscription_count() > 0, 15.0), 'no recorder'
        for i in range(50):
            pub.publish(rotor_message([float(i)] * 4, ticks_to_stamp(i, 30)))
        wait_until_recorded(tmp_path / 'sig', {f'{ros_namespace}/rotor_speed': 50},
                            'the 50 messages')
    finally:
        rec.send_signal(sig)
        _, err = rec.communicate(timeout=15)
        node.destroy_node()
    assert rec.returncode == 0, err
    assert 'wrote 50 messages' in err
    from mcap.reader import make_reader
    with open(tmp_path / 'sig' / 'sig_0.mcap', 'rb') as f:
        summary = make_reader(f).get_summary()
    assert summary is not None and summary.statistics.message_count == 50
    assert summary.chunk_indexes
    with Bag(tmp_path / 'sig', repair=False) as bag:
        assert bag.reader.message_count == 50


def test_the_index_says_which_episodes_and_states_a_late_recorder_missed():
    from quad_rl.bags.index import EpisodeIndex, describe_missed
    store = typestore()
    String = store.types['std_msgs/msg/String']
    dt = 33_333_333

    def start(episode, tick):
        return bytes(store.serialize_cdr(String(data=json.dumps(
            {'episode': episode, 'start_stamp_ns': tick * dt})), 'std_msgs/msg/String'))
    index, whole = EpisodeIndex(), EpisodeIndex()
    # Episodes of 10 states, the start at ticks 1, 11, 21, 31; the recorder joins at tick 15
    # (the end of episode 1 and nothing of episode 0) and loses ticks 25 and 26.
    for i in index, whole:
        for ep in range(4):
            if i is whole or ep >= 2:
                i.observe('/q/episode', (10 * ep + 1) * dt, start(ep, 10 * ep + 1))
        for tick in range(1, 41):
            if i is whole or (tick >= 15 and tick not in (25, 26)):
                i.observe('/q/odom', tick * dt, b'')
    assert whole.missed() == {}
    assert index.missed() == {'/q': {'episodes': [0, 1], 'states_outside_episodes': 6,
                                     'states_missing': 2}}
    assert describe_missed(index.missed())[0].startswith(
        '/q: the start of episode(s) 0..1 was not recorded; 6 state(s) recorded before the '
        'first recorded episode start are in no episode; 2 state(s) are missing')


def test_a_fleets_index_has_each_vehicles_episodes_states_and_outcome():
    import numpy as np

    from quad_rl import cdr
    from quad_rl.bags.index import EpisodeIndex, describe_missed
    store = typestore()
    String = store.types['std_msgs/msg/String']
    dt = 33_333_333

    def record(**info):
        return bytes(store.serialize_cdr(String(data=json.dumps(info)), 'std_msgs/msg/String'))

    def state(tick, vehicles):
        enc = cdr.MultiDofEncoder([f'{v}/base_link' for v in vehicles], 'world',
                                  ('transforms', 'twist'))
        n = len(vehicles)
        return enc.encode(tick * dt, transforms=np.zeros((n, 7)), twist=np.zeros((n, 6)))
    # quad_0 and quad_1 start at tick 1; quad_1 ends at tick 4 (no command for it) and starts
    # again at tick 5, in a state that lists it alone; commands at ticks 1-3 and 5-7, so the
    # bag stops while both run (the last states got a command).
    messages = [('episode', 1, record(vehicles=['quad_0', 'quad_1'], episode=[0, 0],
                                      seed=[11, 12], position_m=[[0, 0, 0.1]] * 2,
                                      start_stamp_ns=1 * dt)),
                ('state', 1, state(1, ['quad_0', 'quad_1']))]
    both = ['quad_0', 'quad_1']
    for tick in (2, 3, 4):
        messages += [('rotor_cmd', tick - 1, b''), ('state', tick, state(tick, both))]
    messages += [('episode', 5, record(vehicles=['quad_1'], episode=[1], seed=[13],
                                       position_m=[[0, 0, 0.1]], start_stamp_ns=5 * dt)),
                 ('state', 5, state(5, ['quad_1']))]
    for tick in (6, 7):
        messages += [('rotor_cmd', tick - 1, b''), ('state', tick, state(tick, both))]
    messages.append(('rotor_cmd', 7, b''))
    whole, late = EpisodeIndex(), EpisodeIndex()
    for rel, tick, data in messages:
        for index in (whole, late):
            if index is whole or tick != 3:  # the late one loses tick 3's messages
                index.observe(f'/fleet_0/fleet/{rel}', tick * dt, data)
    rows = [(e['namespace'], e['episode'], e['seed'], e['states'], e['end_ns'] // dt,
             e['outcome'], e['fleet']) for e in whole.entries()]
    assert rows == [('/quad_0', 0, 11, 6, 7, 'cut short', '/fleet_0'),
                    ('/quad_1', 0, 12, 4, 4, 'ended', '/fleet_0'),
                    ('/quad_1', 1, 13, 3, 7, 'cut short', '/fleet_0')]
    assert whole.missed() == {}
    # The states missing are the fleet's (one fleet/state message lost), not each vehicle's.
    assert late.missed() == {'/fleet_0': {'episodes': [], 'states_outside_episodes': 0,
                                          'states_missing': 1}}
    assert describe_missed(late.missed()) == [
        '/fleet_0: 1 state(s) are missing (the recorder joined late or fell behind: a graph '
        'that waits for recorder/matched is recorded whole)']
    # An end record of the learner names each vehicle's episode by its start.
    whole.observe('/fleet_0/fleet/episode', 7 * dt, record(
        vehicles=['quad_0', 'quad_1'], start_stamp_ns=[1 * dt, 5 * dt], end_stamp_ns=7 * dt,
        outcome='cut short', reason='/fleet_0/simulator went quiet'))
    assert [(e['outcome'], e.get('reason')) for e in whole.entries()] == [
        ('cut short', '/fleet_0/simulator went quiet'), ('ended', None),
        ('cut short', '/fleet_0/simulator went quiet')]


def test_bag_error_for_a_missing_folder(tmp_path):
    with pytest.raises(BagError, match='does not exist'):
        Bag(tmp_path / 'nope')
