"""Node faults over real processes: a simulator, disturbance or reward node killed mid-episode
is named within 2 s; then the env waits for it and goes on from a fresh episode once it is
back, or stops cleanly; the bag marks the episode cut short."""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from quad_rl.bags.index import EpisodeIndex
from quad_rl.bags.reader import Bag
from quad_rl.bags.topics import episode_end_record, typestore
from quad_rl.ros.recording import recording
from quad_rl.processes import NodeLost, node_processes
from quad_rl.ros.graph import node_executable, params_args
from quad_rl.ros.protocol import decode_state, state_of
from process_tree import alive, cmdline, descendants, start_training
from quad_rl.sim.hover_env import HoverTask, HoverTaskConfig
from quad_rl.sim.physics import SimConfig

TASK = HoverTaskConfig(episode_s=2.0)
DISTURBANCE = {'models': ['gaussian'], 'gaussian': {'sigma_n': [0.01] * 3}}
NODES = ('simulator', 'disturbance', 'reward')


def string_cdr(text: str) -> bytes:
    store = typestore()
    return store.serialize_cdr(store.types['std_msgs/msg/String'](data=text),
                               'std_msgs/msg/String')


def test_an_end_record_marks_its_episode_cut_short():
    index = EpisodeIndex()

    def start(episode, t):
        index.observe('/q/episode', t, string_cdr(json.dumps(
            {'episode': episode, 'seed': 1, 'start_stamp_ns': t, 'position_m': [0, 0, 1]})))
    start(0, 100)
    for t in (100, 200, 300):  # the last state got its command: the simulator died
        index.observe('/q/odom', t, b'')
        index.observe('/q/rotor_cmd', t, b'')
    index.observe('/q/episode', 300, string_cdr(episode_end_record(
        100, 300, 'cut short', '/q/simulator went quiet: its process exited')))
    start(1, 400)
    for t in (400, 500):
        index.observe('/q/odom', t, b'')
    index.observe('/q/rotor_cmd', 400, b'')
    entries = index.entries()
    assert [(e['episode'], e['states'], e['outcome']) for e in entries] == [
        (0, 3, 'cut short'), (1, 2, 'ended')]
    assert entries[0]['reason'].startswith('/q/simulator went quiet')
    assert 'reason' not in entries[1]


def small_actions(seed: int = 0):
    rng = np.random.default_rng(seed)
    while True:
        yield rng.uniform(-0.05, 0.05, 4)


def step_until_done(env, actions, limit: int = 30):
    """Step until the episode ends; (steps taken, last info, truncated)."""
    for k in range(1, limit + 1):
        _, _, terminated, truncated, info = env.step(next(actions))
        if terminated or truncated:
            return k, info, truncated
    return limit, info, False


def quiet_lines(err: str) -> list[str]:
    return [line for line in err.splitlines() if 'went quiet' in line]


def stop(proc: subprocess.Popen) -> None:
    if proc.poll() is None:
        proc.send_signal(signal.SIGINT)
        try:
            proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            proc.kill()
            proc.wait()


@pytest.mark.slow
@pytest.mark.parametrize('name', NODES)
def test_a_killed_node_is_named_within_2s_and_the_env_goes_on_once_it_is_back(
        ros_env, ros_namespace, tmp_path, capfd, name):
    from quad_rl.processes import start_node_process
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    actions = small_actions()
    fqn = f'{ros_namespace}/{name}'
    hand = None
    with recording([ros_namespace], tmp_path / 'bags', name='run', env=ros_env,
                   log_dir=tmp_path / 'logs') as bag:
        env = LockstepHoverEnv(TASK, mode='processes', namespace=ros_namespace,
                               log_dir=tmp_path / 'logs', disturbance=DISTURBANCE,
                               on_node_loss='wait', node_wait_s=20.0)
        try:
            env.reset(seed=1)
            for _ in range(10):
                env.step(next(actions))
            os.kill(env.peer_processes[name].pid, signal.SIGKILL)
            killed = time.monotonic()
            steps, info, truncated = step_until_done(env, actions)
            detected_s = time.monotonic() - killed
            # The disturbance node answered the last state before it died: one more step.
            assert truncated and info['cut_short'] == fqn and steps <= 2
            assert detected_s < 2.0
            # Restarted by hand with the same namespace and parameters.
            hand = start_node_process(env.peer_commands[name], ros_env, tmp_path / 'logs',
                                      append=True)
            env.reset()
            steps, _, truncated = step_until_done(env, actions, limit=20)
            assert steps == 20  # a fresh episode runs in lockstep again
        finally:
            env.close()
            if hand is not None:
                stop(hand)
    quiet = quiet_lines(capfd.readouterr().err)
    with capfd.disabled():
        print(f'\n{name}: killed -> named in {detected_s:.3f} s')
    assert len(quiet) == 1 and fqn in quiet[0], quiet
    with Bag(bag) as b:
        episodes = b.episodes()
    assert [(e['episode'], e['outcome']) for e in episodes] == [(0, 'cut short'), (1, 'ended')]
    assert fqn in episodes[0]['reason'] and episodes[0]['states'] in (11, 12)
    # Sim time runs on across the restart, so the bag's episodes do not overlap.
    assert episodes[1]['start_ns'] > episodes[0]['end_ns'] and episodes[1]['states'] == 21


@pytest.mark.slow
def test_on_node_loss_restart_restarts_the_process_the_env_started(ros_env, ros_namespace,
                                                                   tmp_path, capfd):
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    actions = small_actions(1)
    env = LockstepHoverEnv(TASK, mode='processes', namespace=ros_namespace,
                           log_dir=tmp_path / 'logs', on_node_loss='restart', node_wait_s=20.0)
    try:
        env.reset(seed=2)
        for _ in range(5):
            env.step(next(actions))
        old = env.peer_processes['simulator']
        os.kill(old.pid, signal.SIGKILL)
        killed = time.monotonic()
        _, info, truncated = step_until_done(env, actions)
        detected_s = time.monotonic() - killed
        assert truncated and info['cut_short'] == f'{ros_namespace}/simulator'
        env.reset()
        new = env.peer_processes['simulator']
        assert new.pid != old.pid and new.poll() is None
        steps, _, _ = step_until_done(env, actions, limit=20)
        assert steps == 20
    finally:
        env.close()
    assert 'restarted' in capfd.readouterr().err
    with capfd.disabled():
        print(f'\nsimulator (restart): killed -> named in {detected_s:.3f} s')
    assert detected_s < 2.0
    assert new.poll() is not None  # stopped with the env


@pytest.mark.slow
def test_one_of_two_simulators_stepped_together_is_named_within_2s(ros_env, ros_namespace,
                                                                   tmp_path):
    from quad_rl.ros.lockstep_env import LockstepHoverEnv, LockstepVecEnv
    vec = LockstepVecEnv([lambda i=i: LockstepHoverEnv(
        TASK, mode='processes', namespace=f'{ros_namespace}/quad_{i}',
        log_dir=tmp_path / f'logs_{i}') for i in range(2)])
    actions = small_actions(3)
    try:
        vec.seed(4)
        vec.reset()
        for _ in range(5):
            vec.step(np.stack([next(actions), next(actions)]))
        os.kill(vec.envs[1].peer_processes['simulator'].pid, signal.SIGKILL)
        killed = time.monotonic()
        with pytest.raises(NodeLost) as err:
            for _ in range(30):
                vec.step(np.stack([next(actions), next(actions)]))
        detected_s = time.monotonic() - killed
    finally:
        vec.close()
    print(f'\nsimulator 2 of 2 (stop): killed -> named in {detected_s:.3f} s')
    assert err.value.nodes == [f'{ros_namespace}/quad_1/simulator']
    assert detected_s < 2.0


@pytest.mark.slow
def test_a_node_the_env_did_not_start_is_found_quiet_by_its_probe(ros_env, ros_namespace,
                                                                  tmp_path):
    # Graph 'external': no process to poll, so only the parameter-service probe can tell.
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    commands = [[str(node_executable(name))] + params_args(namespace=ros_namespace)
                for name in ('simulator', 'reward')]
    with node_processes(commands, ros_env, tmp_path / 'logs') as (sim, reward):
        env = LockstepHoverEnv(TASK, mode='external', namespace=ros_namespace,
                               peer_timeout_s=20.0)
        try:
            env.reset(seed=3)
            actions = small_actions(2)
            for _ in range(5):
                env.step(next(actions))
            os.kill(reward.pid, signal.SIGKILL)
            killed = time.monotonic()
            with pytest.raises(NodeLost) as err:
                step_until_done(env, actions)
            detected_s = time.monotonic() - killed
        finally:
            env.close()
        assert sim.poll() is None
    print(f'\nreward (external, probe): killed -> named in {detected_s:.3f} s')
    assert err.value.nodes == [f'{ros_namespace}/reward'] and 'probe' in str(err.value)
    assert detected_s < 2.0


NODE_WAIT_S = 3.0


@pytest.mark.slow
@pytest.mark.parametrize('policy', ['stop', 'wait'])
def test_training_stops_with_a_checkpoint_when_a_node_dies(ros_env, tmp_path, policy):
    """stop: at once; wait: once the killed simulator, never restarted, has not come back
    within node_wait_s (design §2: a node that does not come back in time is handled as
    stop)."""
    from stable_baselines3 import PPO
    # Small actions: episodes of ~1 s (the tilt limit ends most), so the kill lands in one
    # more often than between two.
    config = tmp_path / 'train.yaml'
    config.write_text(f'algo: ppo\nnormalize: false\non_node_loss: {policy}\n'
                      f'node_wait_s: {NODE_WAIT_S}\ntask: {{action_scale: 0.005}}\n'
                      'hyperparameters: {n_steps: 256, batch_size: 64}\n')
    # Two envs stepped together (LockstepVecEnv): the second one's simulator is killed.
    cmd = [str(node_executable('quad-rl')), 'train', '--config', str(config), '--graph',
           'processes', '--n-envs', '2', '--steps', '100000', '--out', str(tmp_path)]
    proc = start_training(cmd, ros_env, tmp_path)
    try:
        children = descendants(proc.pid)
        sims = [pid for pid in children if '/lib/quad_rl/simulator\0' in cmdline(pid)]
        assert len(sims) == 2, [cmdline(p) for p in children]
        os.kill(next(p for p in sims if '__ns:=/quad_1\0' in cmdline(p)), signal.SIGKILL)
        killed = time.monotonic()
        _, err = proc.communicate(timeout=60)
        exit_s = time.monotonic() - killed
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    errors = [line for line in err.splitlines() if 'error:' in line]
    print(f'\nquad-rl train ({policy}): simulator killed -> exit {proc.returncode} in '
          f'{exit_s:.1f} s: {errors}')
    assert proc.returncode == 3, err
    assert len(errors) == 1 and '/quad_1/simulator went quiet' in errors[0], err
    assert len(quiet_lines(err)) == 2  # the env's log line and the error line
    if policy == 'wait':  # it did wait for the node, as long as it was told, then stopped
        assert f'did not come back within node_wait_s={NODE_WAIT_S:g} s' in errors[0], err
        assert exit_s >= NODE_WAIT_S
    checkpoint = next(tmp_path.glob('*/checkpoints/latest.zip'))
    assert PPO.load(str(checkpoint), device='cpu').num_timesteps > 0
    assert not [pid for pid in children if alive(pid)]
    with Bag(next(tmp_path.glob('*/bags/*')), repair=False) as bag:
        episodes = [e for e in bag.episodes() if e['namespace'] == '/quad_1']
        states = {t: data for _, _, t, data in bag.messages(['/quad_1/odom'])}
    # Every episode that ended (the last one too, when the kill fell between two) ended as the
    # task ends one: at the time limit or outside the flight envelope.
    task = HoverTask(HoverTaskConfig(), SimConfig())
    for e in episodes:
        if e['outcome'] == 'ended':
            _, pose, twist = decode_state(states[e['end_ns']])
            assert e['states'] == task.max_steps + 1 or task.terminated(state_of(pose, twist)), e
    last = episodes[-1]
    if last['outcome'] != 'ended':
        assert last['outcome'] == 'cut short' and '/quad_1/simulator' in last['reason']


@pytest.mark.slow
def test_training_goes_on_when_the_run_restarts_a_killed_node(ros_env, tmp_path):
    config = tmp_path / 'train.yaml'
    config.write_text('algo: ppo\nnormalize: false\non_node_loss: restart\n'
                      'task: {action_scale: 0.005, episode_s: 2.0}\neval_seeds: [10000]\n'
                      'hyperparameters: {n_steps: 256, batch_size: 64}\n')
    cmd = [str(node_executable('quad-rl')), 'train', '--config', str(config), '--graph',
           'processes', '--n-envs', '2', '--steps', '1024', '--out', str(tmp_path)]
    proc = start_training(cmd, ros_env, tmp_path)
    try:
        sims = [pid for pid in descendants(proc.pid)
                if '/lib/quad_rl/simulator\0' in cmdline(pid)]
        assert len(sims) == 2 and proc.poll() is None
        os.kill(next(p for p in sims if '__ns:=/quad_1\0' in cmdline(p)), signal.SIGKILL)
        out, err = proc.communicate(timeout=90)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    assert proc.returncode == 0, err
    assert len(quiet_lines(err)) == 1 and 'restarted /quad_1/simulator' in err
    share = re.search(r'layout: processes, 2 env\(s\), one node set each; CPU (\d+) % of the '
                      r'(\d+) %', out)
    assert share and 0 < int(share[1]) <= int(share[2]) + 20, out[-500:]
    run = next(tmp_path.glob('hover__*'))
    assert json.loads((run / 'eval.json').read_text())['train_steps'] == 1024
    with Bag(next(run.glob('bags/*'))) as bag:
        everything = bag.episodes()
    episodes = [e for e in everything if e['namespace'] == '/quad_1']
    # The other env never lost a node: all its episodes ended but the one the run stopped in.
    assert all(e['outcome'] == 'ended'
               for e in [e for e in everything if e['namespace'] == '/quad_0'][:-1])
    cut = [e for e in episodes if e['outcome'] == 'cut short']
    if cut:  # killed in an episode: that one ended cut short, and only that one
        assert len(cut) == 1 and '/quad_1/simulator' in cut[0]['reason']
        assert cut[0] is not episodes[-1]  # fresh episodes followed, on sim time that runs on
    else:  # killed in a reset, before the new episode's first state: no episode to cut
        assert 'the answers of the reset services' in quiet_lines(err)[0], err
    starts = [e['start_ns'] for e in episodes]
    assert starts == sorted(starts) and len({e['episode'] for e in episodes}) == len(episodes)


def interrupt_mid_step(env: dict, namespace: str, logs, target: str, sig: int,
                       delay_s: float) -> tuple[int, str]:
    """Fly the PID over simulator, disturbance and reward processes (a controller on many
    episodes, as a new user would), then ``sig`` to ``target`` ``delay_s`` after the states
    flow; returns its exit status and what it printed."""
    import rclpy
    from nav_msgs.msg import Odometry
    from rclpy.node import Node
    from quad_rl.processes import start_node_process
    from quad_rl.ros.protocol import LOOP_QOS
    # 100 physics ticks per control step: the simulator is inside its step callback most of
    # the time, so that is where the signal lands.
    rate = {'pyb_freq_hz': 3000, 'ctrl_freq_hz': 30}
    args = {'simulator': dict(rate, wait_for_disturbance=True, odom_subscribers=4),
            'disturbance': rate, 'reward': {},
            'controller': dict(rate, episodes=100000, reset_reward=True, reset_disturbance=True)}
    procs = {name: start_node_process([str(node_executable(name))] + params_args(
        overrides=values, namespace=namespace), env, logs / target / name)
        for name, values in args.items()}
    context = rclpy.Context()
    rclpy.init(context=context)
    node = Node('watch', namespace=namespace, context=context)
    seen = []
    node.create_subscription(Odometry, 'odom', lambda m: seen.append(1), LOOP_QOS, raw=True)
    from rclpy.experimental import EventsExecutor
    executor = EventsExecutor(context=context)
    executor.add_node(node)
    try:
        deadline = time.monotonic() + 30
        while len(seen) < 30 and time.monotonic() < deadline:
            executor.spin_once(timeout_sec=0.05)
        assert len(seen) >= 30, f'the graph did not fly ({len(seen)} states)'
        until = time.monotonic() + delay_s
        while time.monotonic() < until:
            executor.spin_once(timeout_sec=0.01)
        procs[target].send_signal(sig)
        status = procs[target].wait(timeout=10)
    finally:
        executor.shutdown()
        node.destroy_node()
        rclpy.try_shutdown(context=context)
        for proc in procs.values():
            stop(proc)
    return status, (logs / target / target / f'{target}.log').read_text(errors='replace')


@pytest.mark.slow
@pytest.mark.parametrize('target, sig', [
    ('simulator', signal.SIGINT), ('simulator', signal.SIGTERM), ('simulator', signal.SIGINT),
    ('reward', signal.SIGINT), ('disturbance', signal.SIGTERM), ('controller', signal.SIGINT)],
    ids=['simulator-INT', 'simulator-TERM', 'simulator-INT-again', 'reward-INT',
         'disturbance-TERM', 'controller-INT'])
def test_a_node_interrupted_while_it_steps_ends_quietly(ros_env, ros_namespace, tmp_path,
                                                        target, sig):
    # rclpy's own handler shut the context down under a callback that was publishing, which
    # the executor logged as FATAL with a traceback (3 of 6 stops of a stepping simulator).
    # The random moment lands anywhere in the step: inside a callback or between them.
    delay = float(np.random.default_rng().uniform(0.05, 0.6))
    status, log = interrupt_mid_step(ros_env, ros_namespace, tmp_path, target, sig, delay)
    bad = [line for line in log.splitlines() if 'FATAL' in line or 'Traceback' in line
           or 'Error' in line]
    assert status == 0 and not bad, f'status {status} after {delay:.2f} s: {bad}\n{log[-2000:]}'


@pytest.mark.slow
def test_a_subscriber_count_not_reached_is_a_warning_that_names_it(ros_env, ros_namespace,
                                                                   tmp_path):
    from quad_rl.processes import start_node_process
    # The controller subscribes to odom; the simulator waits for three.
    sim = start_node_process([str(node_executable('simulator'))] + params_args(
        overrides={'odom_subscribers': 3}, namespace=ros_namespace), ros_env, tmp_path)
    try:
        controller = subprocess.run(
            [str(node_executable('controller'))] + params_args(
                overrides={'episodes': 1, 'episode_steps': 5}, namespace=ros_namespace),
            env=ros_env, capture_output=True, text=True, timeout=60)
    finally:
        stop(sim)
    assert controller.returncode == 0, controller.stderr
    log = (tmp_path / 'simulator.log').read_text()
    warned = [line for line in log.splitlines() if 'subscribers matched' in line]
    assert len(warned) == 1 and f'{ros_namespace}/odom has 1 of 3' in warned[0], log


BUSY_NODE = '''
import os, signal, sys, time
from rclpy.node import Node
from std_msgs.msg import String
from quad_rl.ros.runtime import run_node


class Busy(Node):
    """Signals itself inside its own callback, then publishes: where a stepping simulator is
    when Ctrl-C lands."""

    def __init__(self):
        super().__init__('busy')
        self.pub = self.create_publisher(String, 'out', 10)
        self.calls = 0
        self.create_timer(0.01, self.tick)

    def tick(self):
        self.calls += 1
        if self.calls == 3:
            os.kill(os.getpid(), getattr(signal, sys.argv[1]))
            time.sleep(0.05)  # the handler has run by now
        self.pub.publish(String(data='x'))


sys.exit(run_node(Busy, sys.argv[:1]))
'''


@pytest.mark.parametrize('sig', ['SIGINT', 'SIGTERM'])
def test_a_signal_inside_a_callback_lets_it_finish_and_ends_the_node_quietly(
        ros_env, tmp_path, sig):
    script = tmp_path / 'busy.py'
    script.write_text(BUSY_NODE)
    import sys
    done = subprocess.run([sys.executable, str(script), sig], env=ros_env, capture_output=True,
                          text=True, timeout=60)
    out = done.stdout + done.stderr
    assert done.returncode == 0 and 'FATAL' not in out and 'Traceback' not in out, out


@pytest.mark.slow
@pytest.mark.parametrize('name', ['reward', 'simulator'])
def test_a_frozen_node_is_named_and_under_wait_the_run_goes_on_once_it_is_thawed(
        ros_env, ros_namespace, tmp_path, name):
    # SIGSTOP for longer than step_timeout_s: the process is alive (no exit to poll), so only
    # the probe can tell; after SIGCONT it answers again, and its backlog (the states and
    # commands queued while it was frozen) must not step the new episode.
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    actions = small_actions(5)
    env = LockstepHoverEnv(TASK, mode='processes', namespace=ros_namespace,
                           log_dir=tmp_path / 'logs', on_node_loss='wait', node_wait_s=20.0)
    try:
        env.reset(seed=3)
        for _ in range(5):
            env.step(next(actions))
        pid = env.peer_processes[name].pid
        os.kill(pid, signal.SIGSTOP)
        frozen = time.monotonic()
        try:
            _, info, truncated = step_until_done(env, actions)
            detected_s = time.monotonic() - frozen
            assert truncated and info['cut_short'] == f'{ros_namespace}/{name}'
        finally:
            os.kill(pid, signal.SIGCONT)
        env.reset()
        steps, _, _ = step_until_done(env, actions, limit=20)
        assert steps == 20 and env.peer_processes[name].pid == pid  # the same process
    finally:
        env.close()
    print(f'\n{name} (SIGSTOP, wait): frozen -> named in {detected_s:.3f} s')
    assert detected_s < 2.0


@pytest.fixture
def small_disk(tmp_path):
    """A 1.5 MB tmpfs: a recorded run's bag fills it within a few thousand steps."""
    if os.geteuid() != 0:
        pytest.skip('mounting a tmpfs needs root (CI runs as root)')
    disk = tmp_path / 'disk'
    disk.mkdir()
    subprocess.run(['mount', '-t', 'tmpfs', '-o', 'size=1536k', 'tmpfs', str(disk)],
                   check=True)
    yield disk
    subprocess.run(['umount', '-l', str(disk)], check=False)


@pytest.mark.slow
def test_a_full_disk_stops_training_in_one_line_and_keeps_the_bag_and_a_checkpoint(
        ros_env, tmp_path, small_disk):
    """The documented choice: the recorder ends (one error line naming the bag), the run
    stops at its next step with one error line, the checkpoint before is whole, and the bag
    reads (reindexed) once it has room."""
    from stable_baselines3 import PPO
    config = tmp_path / 'train.yaml'
    config.write_text('algo: ppo\ncheckpoint_every_steps: 512\nn_envs: 1\n'
                      'hyperparameters: {n_steps: 256, batch_size: 64}\n')
    cmd = [str(node_executable('quad-rl')), 'train', '--config', str(config), '--graph',
           'processes', '--steps', '1000000', '--out', str(small_disk)]
    proc = subprocess.Popen(cmd, env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    try:
        _, err = proc.communicate(timeout=600)
    finally:
        if proc.poll() is None:
            os.killpg(proc.pid, signal.SIGKILL)
    run = next(small_disk.glob('hover__*'))
    bag = run / 'bags' / run.name
    errors = [line for line in err.splitlines() if 'error:' in line]
    print('\nfull disk:', errors, [line for line in err.splitlines() if 'checkpoint' in line])
    assert proc.returncode == 2, err[-3000:]
    assert len(errors) == 1 and 'No space left on device' in errors[0], err[-3000:]
    assert str(run) in errors[0]  # the bag or the checkpoints, both on that disk
    assert 'Traceback' not in err, err[-3000:]
    assert not [pid for pid in descendants(proc.pid) if alive(pid)]
    # The checkpoint is whole: model, normalization and resume state of one step.
    model = PPO.load(str(run / 'checkpoints' / 'latest.zip'), device='cpu')
    assert model.num_timesteps >= 512
    assert (run / 'checkpoints' / 'latest_vecnormalize.pkl').is_file()
    resume = run / 'checkpoints' / 'latest_resume.pkl'
    if resume.exists():
        import pickle
        assert pickle.loads(resume.read_bytes())['timesteps'] == model.num_timesteps
    assert not list(run.rglob('.*tmp*')), 'a temporary file was left behind'
    # What was recorded before reads back once the bag has room to be reindexed.
    room = tmp_path / 'copy'
    subprocess.run(['cp', '-r', str(bag), str(room)], check=True)
    with Bag(room) as copy:
        assert copy.repaired > 1000
        states = sum(1 for _ in copy.messages(['/quad_0/odom']))
    assert states > 100


def complaint_times(log: str, topic: str) -> tuple[list[float], int]:
    """The log times (s) of a node's lines about ``topic`` and the sum of their held-back
    counts."""
    times, held = [], 0
    for line in log.splitlines():
        if topic in line and ('WARN' in line or 'ERROR' in line):
            times.append(float(line.split('[')[2].split(']')[0]))
            held += sum(int(n) for n in re.findall(r'(\d+) (?:more )?complaint\(s\) held back',
                                                   line))
    return times, held


@pytest.mark.slow
def test_a_rogue_flood_changes_nothing_and_each_node_complains_once_a_second(
        ros_env, ros_namespace, tmp_path):
    # 10 kHz of bad rotor_cmd and odom from another process in the graph's namespace: stale,
    # future, NaN, wrong names, 100 rotors, bytes that are no message. The NaN and oversized
    # commands carry the current state's stamp, so a simulator that kept them would step them.
    from quad_rl.sim.hover_env import HoverEnv
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    from test_lockstep_env import rollout
    disturbance = {'models': ['gaussian'], 'gaussian': {'sigma_n': [0.02] * 3}}
    seeds = [41, 42, 43, 44, 45, 46]
    twin = rollout(HoverEnv(TASK, disturbance=disturbance), seeds)
    # A flooded node falls behind (every message is taken in order), so its answers and
    # probes come late: the flood slows the loop down, and must change nothing else.
    env = LockstepHoverEnv(TASK, mode='processes', namespace=ros_namespace,
                           log_dir=tmp_path / 'logs', disturbance=disturbance,
                           step_timeout_s=10.0)
    rogue = subprocess.Popen([sys.executable, str(Path(__file__).with_name('rogue_publisher.py')),
                              ros_namespace, '10000'], env=ros_env, stdout=subprocess.PIPE,
                             text=True)
    try:
        # A hundred messages of each kind are out before the rollout starts.
        assert [rogue.stdout.readline().strip() for _ in range(2)] == ['flooding', 'flooded']
        started = time.monotonic()
        rows = rollout(env, seeds)
        flooded_s = time.monotonic() - started
    finally:
        env.close()
        rogue.send_signal(signal.SIGINT)
        sent = json.loads(rogue.communicate(timeout=20)[0].strip().splitlines()[-1])
    assert len(rows) == len(twin) and len(twin) > 3 * 30
    for a, b in zip(rows, twin):
        assert np.array_equal(a, b)
    rate = (sent['rotor_cmd'] + sent['odom']) / sent['seconds']
    print(f'\nrogue: {sent} ({rate:.0f} messages/s), {flooded_s:.1f} s of it in the rollout')
    assert rate > 2000 and flooded_s > 2.0  # 10 kHz asked; less on a busy machine
    logs = tmp_path / 'logs'
    for node, topic in [('simulator', 'rotor_cmd'), ('reward', 'odom'),
                        ('disturbance', 'odom')]:
        times, held = complaint_times((logs / f'{node}.log').read_text(), topic)
        gaps = np.diff(times)
        print(f'{node}: {len(times)} lines about {topic}, {held} held back, '
              f'smallest gap {gaps.min() if len(gaps) else float("nan"):.3f} s')
        assert len(times) >= 3 and held > 1000
        assert gaps.min() >= 1.0  # the log stamps: at most one line a second
