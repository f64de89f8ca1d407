"""Bad input, table by table: bad configs (Python API and the command lines) and bad messages
to real node processes over real topics. Each is one line naming the field and the value, and
leaves nothing half-done: no run folder, no output file, no node that started publishing, no
step taken; the node keeps working (a good message afterwards still steps)."""

from __future__ import annotations

import math
import os
import re
import signal
import subprocess
import time
import uuid
from pathlib import Path

import pytest
import yaml

pytest.importorskip('rclpy')

from geometry_msgs.msg import Vector3Stamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from sensor_msgs.msg import JointState  # noqa: E402

from quad_rl.config import ConfigError, from_mapping, load_ros_yaml, split_params  # noqa: E402
from quad_rl.disturbances.params import parse_ros_parameters  # noqa: E402
from quad_rl.disturbances import build_disturbance  # noqa: E402
from quad_rl.paths import share_dir  # noqa: E402
from quad_rl.ros.graph import node_executable, params_args  # noqa: E402
from quad_rl.sim.hover_env import HoverTaskConfig  # noqa: E402
from quad_rl.ros.nodes.controller import EpisodeConfig  # noqa: E402
from quad_rl.ros.protocol import (LOOP_QOS, ROTOR_NAMES, parameter, stamp_ns,  # noqa: E402
                                  ticks_to_stamp)
from quad_rl.ros.nodes.simulator import SimulatorNodeConfig  # noqa: E402
from quad_rl.sim.physics import RPM_TO_RAD_S, SimConfig  # noqa: E402
from quad_rl.control.pid_control import PidConfig  # noqa: E402
from quad_rl.control.reward import RewardConfig  # noqa: E402
from quad_rl.learning.train_config import load_train_config  # noqa: E402

NAN, INF = float('nan'), float('inf')
PYB_HZ, TICKS = 240, 8                 # the simulator's default rates: 30 Hz control
PERIOD_NS = 1_000_000_000 // 30
HOVER = [SimConfig().hover_rpm * RPM_TO_RAD_S] * 4
# A node's log lines (rcutils format); everything else on its stderr is pybullet's banner.
LOG_LINE = re.compile(r'^\[(DEBUG|INFO|WARN|ERROR|FATAL)\]')


def cases(table):
    """pytest params from (id, *values) rows."""
    return [pytest.param(*row[1:], id=row[0]) for row in table]


def assert_one_line_naming(message: str, expected) -> None:
    assert '\n' not in message.strip(), message
    missing = [e for e in expected if e not in message]
    assert not missing, f'{missing} not in {message!r}'


# -- configs through the Python API ------------------------------------------------------------

CONFIGS = [
    ('sim-unknown-key', lambda: from_mapping(SimConfig, {'mass': 0.03}, 'simulator'),
     ['simulator.mass', '0.03']),
    ('sim-wrong-type', lambda: from_mapping(SimConfig, {'mass_kg': 'heavy'}),
     ['mass_kg', "'heavy'"]),
    ('sim-bool-for-int', lambda: from_mapping(SimConfig, {'pyb_freq_hz': True}),
     ['pyb_freq_hz', 'True']),
    ('sim-float-for-int', lambda: from_mapping(SimConfig, {'pyb_freq_hz': 240.0}),
     ['pyb_freq_hz', '240.0']),
    ('sim-out-of-range', lambda: from_mapping(SimConfig, {'mass_kg': -0.027}),
     ['mass_kg', '-0.027']),
    ('sim-nan', lambda: from_mapping(SimConfig, {'kf': NAN}), ['kf', 'nan']),
    ('sim-inf', lambda: from_mapping(SimConfig, {'gravity_mps2': INF}), ['gravity_mps2', 'inf']),
    ('sim-rates-do-not-divide', lambda: from_mapping(SimConfig, {'ctrl_freq_hz': 7}),
     ['ctrl_freq_hz=7', 'pyb_freq_hz=240']),
    ('sim-array-length', lambda: from_mapping(SimConfig, {'initial_position_m': [0, 0]}),
     ['initial_position_m', '[0.0, 0.0]']),
    ('sim-array-element-type',
     lambda: from_mapping(SimConfig, {'initial_position_m': [0, 'a', 1]}),
     ['initial_position_m', "'a'"]),
    ('task-zero-length', lambda: from_mapping(HoverTaskConfig, {'episode_s': 0.0}),
     ['episode_s', '0.0']),
    ('task-inf-target',
     lambda: from_mapping(HoverTaskConfig, {'target_position_m': [0, 0, INF]}),
     ['target_position_m', 'inf']),
    ('reward-mode', lambda: from_mapping(RewardConfig, {'mode': 'best'}), ['mode', "'best'"]),
    ('reward-gains-length', lambda: from_mapping(RewardConfig, {'kp': [1, 2, 3, 4]}),
     ['kp', '[1.0, 2.0, 3.0, 4.0]']),
    ('reward-nan-gain', lambda: from_mapping(RewardConfig, {'kp': [1, 2, 3, 4, NAN]}),
     ['kp', 'nan']),
    ('reward-heads', lambda: from_mapping(RewardConfig, {'heads': 3}), ['heads', '3']),
    ('reward-index', lambda: from_mapping(RewardConfig, {'single_pid_index': 7}),
     ['single_pid_index', '7']),
    ('simulator-file-unknown-key',
     lambda: split_params({'mas_kg': 0.03}, (SimConfig, SimulatorNodeConfig), 'simulator'),
     ['simulator.mas_kg', '0.03']),
    ('simulator-file-wrong-type',
     lambda: split_params({'drag': 'yes'}, (SimConfig, SimulatorNodeConfig), 'simulator'),
     ['drag', "'yes'"]),
    ('controller-file-out-of-range',
     lambda: split_params({'episodes': -1}, (PidConfig, EpisodeConfig), 'controller'),
     ['episodes', '-1']),
    ('controller-file-array-length',
     lambda: split_params({'kp_force': [0.4, 0.4]}, (PidConfig, EpisodeConfig), 'controller'),
     ['kp_force', '[0.4, 0.4]']),
    ('disturbance-unknown-model',
     lambda: parse_ros_parameters({'models': ['hurricane']}), ['model', "'hurricane'"]),
    ('disturbance-models-not-a-list',
     lambda: parse_ros_parameters({'models': 'sine'}), ['models', "'sine'"]),
    ('disturbance-nan',
     lambda: build_disturbance(parse_ros_parameters(
         {'models': ['sine'], 'sine': {'amplitude_n': NAN}})[1]),
     ['sine.amplitude_n', 'nan']),
    ('disturbance-typo-in-unused-section',
     lambda: parse_ros_parameters({'models': ['dryden'], 'sine': {'amplitde_n': 0.1}}),
     ['sine.amplitde_n', '0.1']),
    ('disturbance-non-stationary-arma',
     lambda: build_disturbance(parse_ros_parameters(
         {'models': ['arma_wind'], 'arma_wind': {'p': 1, 'ar': [1.5]}})[1]),
     ['arma_wind.ar', '[1.5]']),
]


@pytest.mark.parametrize('build, expected', cases(CONFIGS))
def test_a_bad_config_is_a_one_line_error_naming_field_and_value(build, expected):
    with pytest.raises(ConfigError) as err:
        build()
    assert_one_line_naming(str(err.value), expected)


TRAIN_CONFIGS = [
    ('unknown-key', 'lr: 0.001', ['lr', '0.001']),
    ('algo', 'algo: dqn', ['algo', "'dqn'"]),
    ('graph', 'graph: cloud', ['graph', "'cloud'"]),
    ('n-envs-zero', 'n_envs: 0', ['n_envs', '0']),
    ('steps-wrong-type', 'total_timesteps: many', ['total_timesteps', "'many'"]),
    ('steps-float', 'total_timesteps: 1000.5', ['total_timesteps', '1000.5']),
    ('eval-seeds-empty', 'eval_seeds: []', ['eval_seeds', '[]']),
    ('eval-seeds-negative', 'eval_seeds: [1, -1]', ['eval_seeds', '[1, -1]']),
    ('hyperparameter-typo', 'hyperparameters: {n_stepz: 64}',
     ['hyperparameters.n_stepz', '64']),
    ('sim-out-of-range', 'sim: {mass_kg: -1.0}', ['mass_kg', '-1.0']),
    ('sim-nan', 'sim: {kf: .nan}', ['kf', 'nan']),
    ('task-inf', 'task: {episode_s: .inf}', ['episode_s', 'inf']),
    ('task-array-length', 'task: {target_position_m: [0, 0]}',
     ['target_position_m', '[0.0, 0.0]']),
    ('reward-mode', 'reward: {mode: best}', ['mode', "'best'"]),
    ('reward-unknown-key', 'reward: {kpp: 1.0}', ['reward.kpp', '1.0']),
    ('disturbance-model', 'disturbance: {models: [hurricane]}', ['model', "'hurricane'"]),
    ('disturbance-nan', 'disturbance: {models: [sine], sine: {amplitude_n: .nan}}',
     ['disturbance.sine.amplitude_n', 'nan']),
    ('not-a-mapping', '- ppo\n- sac',
     ['training config', 'bad.yaml', 'a YAML mapping, got a list']),
    ('seed-negative', 'seed: -1', ['seed', '-1', '[0, 4294967295]']),
    ('seed-too-large', 'seed: 4294967296', ['seed', '4294967296']),
    ('hyperparameter-type', 'hyperparameters: {learning_rate: fast}',
     ['hyperparameters.learning_rate', "'fast'", 'a number']),
    ('hyperparameter-int', 'hyperparameters: {n_steps: 1e3}',
     ['hyperparameters.n_steps', '1000.0', 'an integer']),
    ('yaml-syntax', 'algo: [ppo', ['cannot read training config', 'bad.yaml']),
]


@pytest.mark.parametrize('text, expected', cases(TRAIN_CONFIGS))
def test_a_bad_training_config_is_a_one_line_error(tmp_path, text, expected):
    path = tmp_path / 'bad.yaml'
    path.write_text(text)
    with pytest.raises(ConfigError) as err:
        load_train_config(path)
    assert_one_line_naming(str(err.value), expected)


def test_a_long_file_that_is_not_a_mapping_is_not_printed(tmp_path):
    path = tmp_path / 'bad.yaml'
    path.write_text('\n'.join(f'- item {i}' for i in range(1000)))
    with pytest.raises(ConfigError) as err:
        load_train_config(path)
    assert 'item' not in str(err.value) and len(str(err.value)) < 200


@pytest.mark.parametrize('text, value', [('1e9', 1e9), ('1.0e9', 1e9), ('+2.5E-3', 2.5e-3),
                                         ('.5e3', 500.0), ('1e+9', 1e9), ('1.5', 1.5)])
def test_numbers_are_read_as_ros_2_parameter_files_read_them(tmp_path, text, value):
    # PyYAML alone reads 1e9 and 1.0e9 as strings; rcl's parser as doubles.
    path = tmp_path / 'train.yaml'
    path.write_text(f'task: {{episode_s: {text}}}')
    task, _, _ = load_train_config(path).configs()
    assert task.episode_s == value and isinstance(task.episode_s, float)
    path.write_text(f'/**/simulator:\n  ros__parameters:\n    mass_kg: {text}\n')
    assert load_ros_yaml(path, 'simulator') == {'mass_kg': value}


@pytest.mark.parametrize('options, config, expected', [
    (['--seed', '-1'], None, ['seed', '-1']),
    ([], {'hyperparameters': {'learning_rate': 'fast'}},
     ['hyperparameters.learning_rate', "'fast'"]),
    ([], ['not', 'a', 'mapping'], ['training config', 'got a list']),
], ids=['seed', 'hyperparameter-type', 'not-a-mapping'])
def test_quad_rl_train_refuses_bad_input_before_making_anything(
        tmp_path, capsys, options, config, expected):
    from quad_rl.cli import main
    path = share_dir() / 'config' / 'train_hover.yaml'
    if config is not None:
        path = tmp_path / 'bad.yaml'
        base = yaml.safe_load((share_dir() / 'config' / 'train_hover.yaml').read_text())
        path.write_text(yaml.safe_dump(dict(base, **config) if isinstance(config, dict)
                                       else config))
    out = tmp_path / 'runs'
    status = main(['train', '--config', str(path), '--graph', 'in-process', '--out', str(out),
                   *options])
    captured = capsys.readouterr()
    lines = [line for line in captured.err.splitlines() if line.strip()]
    assert status == 2 and not out.exists(), captured
    assert len(lines) == 1 and lines[0].startswith('quad-rl train: error: '), captured
    assert_one_line_naming(lines[0], expected)


# -- configs through the command lines ---------------------------------------------------------

def _run(cmd, env, timeout=60) -> subprocess.CompletedProcess:
    return subprocess.run([str(c) for c in cmd], env=env, capture_output=True, text=True,
                          timeout=timeout)


def _stderr_lines(proc) -> list[str]:
    return [line for line in proc.stderr.splitlines()
            if line.strip() and 'pybullet build time' not in line]


TRAIN_CLI = [
    ('hyperparameter-typo', {'hyperparameters': {'n_stepz': 64}}, [],
     ['hyperparameters.n_stepz', '64']),
    ('disturbance-nan', {'disturbance': {'models': ['sine'], 'sine': {'amplitude_n': NAN}}},
     [], ['sine.amplitude_n', 'nan']),
    ('steps-option', None, ['--steps', '-5'], ['total_timesteps', '-5']),
]


@pytest.mark.slow  # each imports torch and stable-baselines3 (~5 s)
@pytest.mark.parametrize('config, options, expected', cases(TRAIN_CLI))
def test_quad_rl_train_with_bad_input_exits_2_and_makes_no_run_folder(
        ros_env, tmp_path, config, options, expected):
    path = share_dir() / 'config' / 'train_hover.yaml'
    if config is not None:
        path = tmp_path / 'bad.yaml'
        path.write_text(yaml.safe_dump(dict(yaml.safe_load(
            (share_dir() / 'config' / 'train_hover.yaml').read_text()), **config)))
    out = tmp_path / 'runs'
    proc = _run([node_executable('quad-rl'), 'train', '--config', path, '--graph', 'processes',
                 '--out', out, *options], ros_env)
    lines = _stderr_lines(proc)
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and lines[0].startswith('quad-rl train: error: '), proc.stderr
    assert_one_line_naming(lines[0], expected)
    assert not out.exists() or not any(out.iterdir())


DISTURBANCES_CLI = [
    ('unknown-model', ['--model', 'hurricane'], None, ['model', "'hurricane'"]),
    ('negative-duration', ['--duration', '-1'], None, ['duration', '-1.0']),
    ('nan-step', ['--dt', 'nan'], None, ['dt', 'nan']),
    ('bad-config-file', [], {'disturbance': {'ros__parameters': {
        'models': ['sine'], 'sine': {'amplitude_n': INF}}}}, ['sine.amplitude_n', 'inf']),
]


@pytest.mark.parametrize('options, config, expected', cases(DISTURBANCES_CLI))
def test_quad_rl_disturbances_with_bad_input_exits_2_and_writes_nothing(
        tmp_path, options, config, expected):
    out = tmp_path / 'out'
    out.mkdir()
    if config is not None:
        (tmp_path / 'd.yaml').write_text(yaml.safe_dump(config))
        options = options + ['--config', str(tmp_path / 'd.yaml')]
    proc = _run([node_executable('quad-rl'), 'disturbances', *options, '--csv', out / 'd.csv',
                 '--png', out / 'd.png'], dict(os.environ))
    lines = _stderr_lines(proc)
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1 and 'error' in lines[0], proc.stderr
    assert_one_line_naming(lines[0], expected)
    assert list(out.iterdir()) == []  # no CSV, no PNG, no temporary left behind


def test_quad_rl_fly_with_a_bad_parameter_file_exits_2_and_writes_nothing(ros_env, tmp_path):
    config = tmp_path / 'config'
    config.mkdir()
    (config / 'simulator.yaml').write_text(yaml.safe_dump(
        {'simulator': {'ros__parameters': {'drag': True, 'gound_effect': False}}}))
    (config / 'controller.yaml').write_text(
        (share_dir() / 'config' / 'controller.yaml').read_text())
    out = tmp_path / 'fly'
    proc = _run([node_executable('quad-rl'), 'fly', '--config-dir', config, '--out', out],
                ros_env)
    lines = _stderr_lines(proc)
    assert proc.returncode == 2, proc.stderr
    assert len(lines) == 1, proc.stderr
    assert_one_line_naming(lines[0], ['simulator.gound_effect', 'False'])
    assert not out.exists()


NODE_PARAMETERS = [
    ('simulator-unknown', 'simulator', ['-p', 'mas_kg:=0.03'], ['simulator.mas_kg', '0.03']),
    ('simulator-wrong-type', 'simulator', ['-p', 'mass_kg:=heavy'], ['mass_kg', "'heavy'"]),
    ('simulator-array-length', 'simulator', ['-p', 'initial_position_m:=[0.0, 1.0]'],
     ['initial_position_m', '[0.0, 1.0]']),
    ('simulator-params-file-unknown', 'simulator',
     {'simulator': {'ros__parameters': {'drag': True, 'gound_effect': False}}},
     ['simulator.gound_effect', 'False']),
    ('simulator-negative-subscribers', 'simulator', ['-p', 'odom_subscribers:=-1'],
     ['odom_subscribers', '-1']),
    ('reward-mode', 'reward', ['-p', 'mode:=best'], ['mode', "'best'"]),
    ('reward-inf-gain', 'reward', ['-p', 'kp:=[1.0, 2.0, 1.0, 1.0, .inf]'], ['kp', 'inf']),
    ('disturbance-unknown-model', 'disturbance', ['-p', 'models:=[hurricane]'],
     ['model', "'hurricane'"]),
    ('disturbance-nan-in-unused-section', 'disturbance', ['-p', 'sine.amplitude_n:=.nan'],
     ['sine.amplitude_n', 'nan']),
    ('controller-out-of-range', 'controller', ['-p', 'episodes:=-1'], ['episodes', '-1']),
    ('controller-unknown', 'controller', ['-p', 'episode:=3'], ['controller.episode', '3']),
    ('recorder-unknown', 'recorder', ['-p', 'namespace:=/quad_0'],
     ['recorder.namespace', "'/quad_0'"]),
]


@pytest.mark.parametrize('executable, args, expected', cases(NODE_PARAMETERS))
def test_a_bad_node_parameter_exits_2_with_one_error_line_before_starting(
        ros_env, tmp_path, executable, args, expected):
    if isinstance(args, dict):
        (tmp_path / 'params.yaml').write_text(yaml.safe_dump(args))
        args = ['--params-file', str(tmp_path / 'params.yaml')]
    proc = _run([node_executable(executable), '--ros-args', *args], ros_env, timeout=30)
    lines = _stderr_lines(proc) + [line for line in proc.stdout.splitlines()
                                   if line.strip() and 'pybullet' not in line]
    assert proc.returncode == 2, proc.stderr
    # Nothing but the error: no "ready" line, so the node never got as far as its topics.
    assert len(lines) == 1 and lines[0].startswith('[ERROR]'), proc.stderr
    assert_one_line_naming(lines[0], expected)


# -- messages to real node processes over real topics ------------------------------------------

class NodeProcess:
    """One installed node executable under test, in a namespace of its own, and a probe node
    in this process that talks to it over that namespace's topics. The node's log lines are
    read back from its output file."""

    def __init__(self, name: str, overrides: dict, domain, log_dir: Path):
        env, context = domain
        self.name = name
        self.namespace = f'/bad{uuid.uuid4().hex[:10]}'
        self.log = log_dir / f'{name}.log'
        # Every complaint gets its line: the cases follow each other faster than the one
        # line a second a node writes by default (test_faults floods one).
        cmd = [str(node_executable(name))] + params_args(
            overrides=dict(overrides, complaint_period_s=0.0), namespace=self.namespace)
        with open(self.log, 'wb') as out:
            self.proc = subprocess.Popen(cmd, env=env, stdout=out, stderr=subprocess.STDOUT)
        self.node = Node('probe', context=context, namespace=self.namespace)
        self.executor = SingleThreadedExecutor(context=context)
        self.executor.add_node(self.node)
        self.stepped = False

    def spin_until(self, ok, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not ok() and time.monotonic() < deadline:
            assert self.proc.poll() is None, f'{self.name} exited: {self.log.read_text()}'
            self.executor.spin_once(timeout_sec=0.01)
        return ok()

    def spin_for(self, seconds: float) -> None:
        self.spin_until(lambda: False, seconds)

    def connect(self, ready, timeout_s: float = 30.0) -> None:
        assert self.spin_until(ready, timeout_s), (
            f'the {self.name} node did not connect: {self.log.read_text()}')

    def log_lines(self) -> list[str]:
        return [line for line in self.log.read_text(errors='replace').splitlines()
                if LOG_LINE.match(line)]

    def call(self, client, **values):
        future = client.call_async(SetParameters.Request(
            parameters=[parameter(k, v) for k, v in values.items()]))
        assert self.spin_until(future.done), f'no answer from {client.srv_name}'
        return future.result().results[0]

    def one_new_line(self, before: int) -> str:
        """The one log line the node wrote since ``before`` lines (waits for it, then a
        little longer for a second one that must not come)."""
        assert self.spin_until(lambda: len(self.log_lines()) > before), (
            f'the {self.name} node logged nothing about it')
        self.spin_for(0.3)
        new = self.log_lines()[before:]
        assert len(new) == 1, new
        return new[0]

    def healthy(self) -> bool:
        """Running, and it stepped on the good message that ended the last case (``stepped``,
        set by a case that passed) or steps on one now."""
        if self.proc.poll() is not None:
            return False
        if self.stepped:
            return True
        try:
            self.good_step()
        except AssertionError:
            return False
        return True

    def close(self) -> None:
        self.executor.shutdown()
        self.node.destroy_node()
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGINT)
        try:
            self.proc.wait(timeout=10)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            self.proc.wait()


def _odometry(tick: int, position=(0.0, 0.0, 1.0), orientation=(0.0, 0.0, 0.0, 1.0),
              linear=(0.0, 0.0, 0.0), angular=(0.0, 0.0, 0.0)) -> Odometry:
    msg = Odometry()
    msg.header.stamp = ticks_to_stamp(tick, PYB_HZ)
    msg.header.frame_id, msg.child_frame_id = 'world', 'base_link'
    pose, twist = msg.pose.pose, msg.twist.twist
    pose.position.x, pose.position.y, pose.position.z = position
    o = pose.orientation
    o.x, o.y, o.z, o.w = orientation
    twist.linear.x, twist.linear.y, twist.linear.z = linear
    twist.angular.x, twist.angular.y, twist.angular.z = angular
    return msg


def _seconds(stamp) -> str:
    return f'{stamp_ns(stamp) * 1e-9:.9f}'


class SimulatorUnderTest(NodeProcess):
    """The simulator with wait_for_disturbance: the probe plays the learner (rotor_cmd,
    reset) and the disturbance node (disturbance/wrench and disturbance/wind)."""

    def __init__(self, domain, log_dir):
        super().__init__('simulator', {'wait_for_disturbance': True}, domain, log_dir)
        n = self.node
        self.states: list[Odometry] = []
        self.answers = self.states  # what a bad message must not add to (check_bad_message)
        odom = n.create_subscription(Odometry, 'odom', self.states.append, LOOP_QOS)
        self.cmd_pub = n.create_publisher(JointState, 'rotor_cmd', LOOP_QOS)
        self.wrench_pub = n.create_publisher(WrenchStamped, 'disturbance/wrench', LOOP_QOS)
        self.wind_pub = n.create_publisher(Vector3Stamped, 'disturbance/wind', LOOP_QOS)
        self.reset_client = n.create_client(SetParameters, 'reset')
        self.connect(lambda: odom.get_publisher_count() > 0
                     and self.cmd_pub.get_subscription_count() > 0
                     and self.wrench_pub.get_subscription_count() > 0
                     and self.wind_pub.get_subscription_count() > 0
                     and self.reset_client.service_is_ready())
        self.reset(seed=1)

    @property
    def stamp(self):
        return self.states[-1].header.stamp

    def reset(self, **values) -> None:
        count = len(self.states)
        assert self.call(self.reset_client, **values).successful
        assert self.spin_until(lambda: len(self.states) > count), 'a reset gave no state'

    def command(self, velocity, stamp=None, names=ROTOR_NAMES) -> None:
        msg = JointState(name=list(names), velocity=[float(v) for v in velocity])
        msg.header.stamp = stamp or self.stamp
        self.cmd_pub.publish(msg)

    def disturbance(self, force=(0.0, 0.0, 0.0), torque=(0.0, 0.0, 0.0),
                    wind=(0.0, 0.0, 0.0), stamp=None) -> None:
        wrench = WrenchStamped()
        wrench.header.stamp = stamp or self.stamp
        f, t = wrench.wrench.force, wrench.wrench.torque
        (f.x, f.y, f.z), (t.x, t.y, t.z) = force, torque
        vector = Vector3Stamped()
        vector.header.stamp = stamp or self.stamp
        vector.vector.x, vector.vector.y, vector.vector.z = wind
        self.wrench_pub.publish(wrench)
        self.wind_pub.publish(vector)

    def good_step(self) -> None:
        stamp, count = self.stamp, len(self.states)
        # The disturbance first: a rejected command that had been kept would step right now.
        self.disturbance(stamp=stamp)
        self.command(HOVER, stamp=stamp)
        assert self.spin_until(lambda: len(self.states) > count), 'a good command did not step'
        self.spin_for(0.05)
        assert len(self.states) == count + 1
        assert abs(stamp_ns(self.stamp) - stamp_ns(stamp) - PERIOD_NS) <= 1  # whole ns


# Each message case: (id, prepare, send). prepare(node) sets the scene (good steps, a reset)
# and returns what send needs; send(node, that) sends the bad message and returns what its
# log line must name.

def _good_step_first(sim):
    sim.good_step()  # so there is an earlier state of this episode
    return sim.states[-2].header.stamp


def _reset_first(sim):
    old = sim.stamp
    sim.reset(seed=2)
    return old


def _stale_command(sim, old):
    sim.command(HOVER, stamp=old)
    return ['stale rotor_cmd', f'header.stamp={_seconds(old)}']


def _early_command(sim, _):
    s = sim.stamp
    early = type(s)(sec=s.sec, nanosec=s.nanosec + 1)
    sim.command(HOVER, stamp=early)
    return ['early rotor_cmd', f'header.stamp={_seconds(early)}']


def _bad_reset(values, expected):
    def send(node, _):
        result = node.call(node.reset_client, **values)
        assert not result.successful
        assert_one_line_naming(result.reason, expected)
        return expected
    return send


def _command(velocity, expected, names=ROTOR_NAMES):
    def send(sim, _):
        sim.command(velocity, names=names)
        return expected
    return send


def _disturbance(expected, **values):
    def send(sim, _):
        sim.disturbance(**values)
        return expected
    return send


SIMULATOR_MESSAGES = [
    ('rotor_cmd-nan', None, _command([NAN] * 4, ['rotor_cmd', '[nan, nan, nan, nan]'])),
    ('rotor_cmd-inf', None, _command([INF] + HOVER[1:], ['rotor_cmd', 'inf'])),
    ('rotor_cmd-negative', None, _command([-100.0] * 4, ['rotor_cmd', '-100.0'])),
    ('rotor_cmd-3-speeds', None, _command(HOVER[:3], ['rotor_cmd', '4 rotor speeds'])),
    ('rotor_cmd-5-speeds', None, _command(HOVER + [1.0], ['rotor_cmd', '4 rotor speeds'])),
    ('rotor_cmd-wrong-names', None, _command(HOVER, ['rotor_cmd names', "['a', 'b', 'c', 'd']"],
                                             names=['a', 'b', 'c', 'd'])),
    ('rotor_cmd-stale-step', _good_step_first, _stale_command),
    ('rotor_cmd-from-the-last-episode', _reset_first, _stale_command),
    ('rotor_cmd-early', None, _early_command),
    ('wrench-nan-force', None, _disturbance(['disturbance/wrench',
                                             'wrench.force=[nan, 0.0, 0.0]'],
                                            force=(NAN, 0.0, 0.0))),
    ('wrench-inf-torque', None, _disturbance(['disturbance/wrench',
                                              'wrench.torque=[0.0, 0.0, -inf]'],
                                             torque=(0.0, 0.0, -INF))),
    ('wind-nan', None, _disturbance(['disturbance/wind', 'vector=[0.0, nan, 0.0]'],
                                    wind=(0.0, NAN, 0.0))),
    ('reset-unknown-parameter', None, _bad_reset({'sed': 1}, ["'sed'"])),
    ('reset-bad-position', None, _bad_reset({'position_m': [0.0, 1.0]},
                                            ['position_m', '[0.0, 1.0]'])),
    ('reset-nan-velocity', None, _bad_reset({'velocity_mps': [NAN, 0.0, 0.0]},
                                            ['velocity_mps', 'nan'])),
]


class SharedNode:
    """The node process that a class's cases share (one start per class, not per case),
    handed to a case only while it is healthy (NodeProcess.healthy) and started afresh
    otherwise: a case that crashed or wedged it fails alone, not every case after it."""

    def __init__(self, start):
        self._start = start
        self.node = None

    def get(self) -> NodeProcess:
        if self.node is not None and not self.node.healthy():
            self.node.close()
            self.node = None
        if self.node is None:
            self.node = self._start()
        self.node.stepped = False  # until this case ends with a good step
        return self.node

    def close(self) -> None:
        if self.node is not None:
            self.node.close()


@pytest.fixture(scope='class')
def shared_node(request, domain, tmp_path_factory):
    """The class's NODE (a NodeProcess class), shared by its cases."""
    under_test = request.cls.NODE
    shared = SharedNode(lambda: under_test(domain, tmp_path_factory.mktemp(under_test.__name__)))
    yield shared
    shared.close()


@pytest.fixture
def node(shared_node) -> NodeProcess:
    return shared_node.get()


def check_bad_message(node, prepare, send) -> None:
    """One bad message: one log line naming what ``send`` says, no answer, and the node
    still answers a good one afterwards."""
    context = prepare(node) if prepare else None
    before, count = len(node.log_lines()), len(node.answers)
    expected = send(node, context)
    assert_one_line_naming(node.one_new_line(before), expected)
    assert len(node.answers) == count
    node.good_step()
    node.stepped = True


class TestSimulatorMessages:
    NODE = SimulatorUnderTest

    @pytest.mark.parametrize('prepare, send', cases(SIMULATOR_MESSAGES))
    def test_is_one_line_no_step_and_the_simulator_keeps_stepping(self, node, prepare, send):
        check_bad_message(node, prepare, send)


class RewardUnderTest(NodeProcess):
    """The reward node; the probe plays the simulator (odom) and the learner (reward/reset)."""

    def __init__(self, domain, log_dir):
        super().__init__('reward', {'mode': 'frozen'}, domain, log_dir)
        n = self.node
        self.answers: list[JointState] = []
        self.odom_pub = n.create_publisher(Odometry, 'odom', LOOP_QOS)
        rewards = n.create_subscription(JointState, 'reward', self.answers.append, LOOP_QOS)
        self.reset_client = n.create_client(SetParameters, 'reward/reset')
        self.connect(lambda: self.odom_pub.get_subscription_count() > 0
                     and rewards.get_publisher_count() > 0
                     and self.reset_client.service_is_ready())
        self.tick = 8 * TICKS
        assert self.call(self.reset_client, seed=0, episode=0).successful
        self.good_step()

    def odom(self, tick: int, **fields) -> None:
        self.odom_pub.publish(_odometry(tick, **fields))

    def bad_state(self, **fields):
        """A new state with bad fields."""
        self.tick += TICKS
        self.odom(self.tick, **fields)
        return _seconds(ticks_to_stamp(self.tick, PYB_HZ))

    def good_step(self) -> None:
        self.tick += TICKS
        count = len(self.answers)
        self.odom(self.tick, position=(0.1, 0.0, 0.9))
        assert self.spin_until(lambda: len(self.answers) > count), 'a good state got no reward'
        assert stamp_ns(self.answers[-1].header.stamp) == stamp_ns(
            ticks_to_stamp(self.tick, PYB_HZ))
        assert all(math.isfinite(v) for v in self.answers[-1].position)


def _observer_reset_first(node):
    assert node.call(node.reset_client, seed=0, episode=1).successful
    return 3 * TICKS  # a state of the episode before


def _stale_odom(node, ticks_back):
    tick = node.tick - (ticks_back or 0)
    node.odom(tick)
    return ['stale odom', f'header.stamp={_seconds(ticks_to_stamp(tick, PYB_HZ))}']


def _bad_state(expected, **fields):
    def send(node, _):
        node.bad_state(**fields)
        return expected
    return send


def _state_cases(node: str):
    return [
        (f'{node}-odom-nan-position', None, _bad_state(['pose.pose.position=[nan, 0.0, 1.0]'],
                                                       position=(NAN, 0.0, 1.0))),
        (f'{node}-odom-inf-position', None, _bad_state(['pose.pose.position=[0.0, 0.0, inf]'],
                                                       position=(0.0, 0.0, INF))),
        (f'{node}-odom-nan-orientation', None, _bad_state(
            ['pose.pose.orientation=[0.0, 0.0, nan, 1.0]'], orientation=(0.0, 0.0, NAN, 1.0))),
        (f'{node}-odom-inf-velocity', None, _bad_state(['twist.twist.linear=[-inf, 0.0, 0.0]'],
                                                       linear=(-INF, 0.0, 0.0))),
        (f'{node}-odom-nan-rates', None, _bad_state(['twist.twist.angular=[0.0, nan, 0.0]'],
                                                    angular=(0.0, NAN, 0.0))),
        (f'{node}-odom-same-stamp-again', None, _stale_odom),
        (f'{node}-odom-from-before-the-episode', _observer_reset_first, _stale_odom),
        (f'{node}-reset-unknown-parameter', None, _bad_reset({'sed': 1}, ["'sed'"])),
    ]


REWARD_MESSAGES = _state_cases('reward') + [
    ('reward-reset-negative-seed', None, _bad_reset({'seed': -1}, ['seed=-1'])),
    ('reward-reset-string-episode', None, _bad_reset({'episode': 'first'},
                                                     ["episode='first'"])),
]


class TestRewardMessages:
    NODE = RewardUnderTest

    @pytest.mark.parametrize('prepare, send', cases(REWARD_MESSAGES))
    def test_is_one_line_no_reward_and_the_node_goes_on(self, node, prepare, send):
        check_bad_message(node, prepare, send)


class DisturbanceUnderTest(RewardUnderTest):
    """The disturbance node (Dryden wind, which depends on the state); the probe plays the
    simulator (odom, disturbance/reset) and reads disturbance/wrench and disturbance/wind."""

    def __init__(self, domain, log_dir):
        NodeProcess.__init__(self, 'disturbance', {}, domain, log_dir)
        n = self.node
        self.answers: list = []
        self.odom_pub = n.create_publisher(Odometry, 'odom', LOOP_QOS)
        wrench = n.create_subscription(WrenchStamped, 'disturbance/wrench', self.answers.append,
                                       LOOP_QOS)
        wind = n.create_subscription(Vector3Stamped, 'disturbance/wind', self.answers.append,
                                     LOOP_QOS)
        self.reset_client = n.create_client(SetParameters, 'disturbance/reset')
        self.connect(lambda: self.odom_pub.get_subscription_count() > 0
                     and wrench.get_publisher_count() > 0 and wind.get_publisher_count() > 0
                     and self.reset_client.service_is_ready())
        self.tick = 8 * TICKS
        assert self.call(self.reset_client, seed=0, episode=0).successful
        self.good_step()

    def good_step(self) -> None:
        self.tick += TICKS
        count = len(self.answers)
        self.odom(self.tick, linear=(0.3, 0.0, 0.0))
        assert self.spin_until(lambda: len(self.answers) >= count + 2), 'no disturbance for it'
        stamp = stamp_ns(ticks_to_stamp(self.tick, PYB_HZ))
        assert [stamp_ns(m.header.stamp) for m in self.answers[count:]] == [stamp, stamp]
        wrench = next(m for m in self.answers[count:] if isinstance(m, WrenchStamped))
        wind = next(m for m in self.answers[count:] if isinstance(m, Vector3Stamped))
        assert all(math.isfinite(v) for v in (wrench.wrench.force.x, wind.vector.x,
                                              wind.vector.y, wind.vector.z))


DISTURBANCE_MESSAGES = _state_cases('disturbance') + [
    ('disturbance-reset-negative-episode', None, _bad_reset({'episode': -1},
                                                            ['episode=-1'])),
]


class TestDisturbanceMessages:
    NODE = DisturbanceUnderTest

    @pytest.mark.parametrize('prepare, send', cases(DISTURBANCE_MESSAGES))
    def test_is_one_line_no_answer_and_the_node_goes_on(self, node, prepare, send):
        check_bad_message(node, prepare, send)

    def test_a_case_that_broke_the_shared_node_fails_alone(self, shared_node):
        """What the cases above share: a node that a case left working is kept (after a case
        that failed half-way it must step again first); one that a case killed is replaced
        by a fresh one that steps, so the next case does not fail for it."""
        first = shared_node.get()  # a case that fails before its last good step: the node
        assert shared_node.get() is first  # still steps, so it is kept
        os.kill(first.proc.pid, signal.SIGKILL)  # a case that crashed it
        first.proc.wait()
        second = shared_node.get()
        assert second is not first and second.proc.poll() is None
        second.good_step()
