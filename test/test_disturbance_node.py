"""The disturbance node: one wrench and one wind per new state, reseeded per episode, and the
lockstep flight it drives (installed executables over real topics, each in its own domain)."""

from __future__ import annotations

import math
import subprocess
import time
from pathlib import Path

import numpy as np
import pytest
import yaml

pytest.importorskip('rclpy')

from geometry_msgs.msg import Vector3Stamped, WrenchStamped  # noqa: E402
from nav_msgs.msg import Odometry  # noqa: E402
from rcl_interfaces.srv import SetParameters  # noqa: E402
from rclpy.executors import SingleThreadedExecutor  # noqa: E402
from rclpy.node import Node  # noqa: E402
from rclpy.parameter import Parameter  # noqa: E402
from rclpy.task import Future  # noqa: E402

from quad_rl.config import episode_seed  # noqa: E402
from quad_rl.disturbances.params import parse_ros_parameters  # noqa: E402
from quad_rl.disturbances import DisturbanceInput, build_disturbance  # noqa: E402
from quad_rl.processes import node_processes  # noqa: E402
from quad_rl.ros.graph import node_executable, params_args  # noqa: E402
from quad_rl.ros.protocol import LOOP_QOS, parameter, stamp_ns, ticks_to_stamp  # noqa: E402
from quad_rl.ros.nodes.disturbance import DisturbanceNode  # noqa: E402
from quad_rl.ros.runtime import spin  # noqa: E402
from quad_rl.sim.physics import SimConfig  # noqa: E402
from quad_rl.control.pid_control import PidConfig  # noqa: E402

PYB_HZ, CTRL_HZ = 240, 30
TICKS = PYB_HZ // CTRL_HZ
DT = 1.0 / CTRL_HZ
# Printed on stderr by `import pybullet`, which every node imports with quad_rl.sim.physics.
PYBULLET_BANNER = 'pybullet build time'


def _executable(name: str) -> str:
    try:
        return str(node_executable(name))
    except FileNotFoundError as exc:
        pytest.skip(str(exc))


class LoopRecorder(Node):
    """Records odom (t, x, y, z) and every disturbance/wrench and disturbance/wind (t, x, y, z);
    ``done`` completes once ``expected`` of each (of odom only, without disturbance) are in."""

    def __init__(self, expected: int, with_disturbance: bool = True, **kwargs):
        super().__init__('loop_recorder', **kwargs)
        self.expected = expected
        self.with_disturbance = with_disturbance
        self.odom: list[tuple] = []
        self.wrench: list[tuple] = []
        self.wind: list[tuple] = []
        self.frames: set[str] = set()
        self.done = Future()
        self.odom_sub = self.create_subscription(Odometry, 'odom', self._on_odom, LOOP_QOS)
        self.wrench_sub = self.create_subscription(WrenchStamped, 'disturbance/wrench',
                                                   self._on_wrench, LOOP_QOS)
        self.create_subscription(Vector3Stamped, 'disturbance/wind', self._on_wind, LOOP_QOS)

    def _on_odom(self, msg: Odometry) -> None:
        p = msg.pose.pose.position
        self._add(self.odom, msg.header, (p.x, p.y, p.z))

    def _on_wrench(self, msg: WrenchStamped) -> None:
        f = msg.wrench.force
        self._add(self.wrench, msg.header, (f.x, f.y, f.z))

    def _on_wind(self, msg: Vector3Stamped) -> None:
        v = msg.vector
        self._add(self.wind, msg.header, (v.x, v.y, v.z))

    def _add(self, rows: list, header, xyz) -> None:
        if rows is not self.odom:
            self.frames.add(header.frame_id)
        rows.append((stamp_ns(header.stamp), *xyz))
        streams = (self.odom, self.wrench, self.wind) if self.with_disturbance else (self.odom,)
        if min(map(len, streams)) >= self.expected and not self.done.done():
            self.done.set_result(True)

    def wait_until(self, ok, what: str, timeout_s: float = 10.0) -> None:
        """Block until ``ok()`` (graph queries need no spinning)."""
        deadline = time.monotonic() + timeout_s
        while not ok():
            if time.monotonic() > deadline:
                raise TimeoutError(f'{what} after {timeout_s} s')
            time.sleep(0.01)


def _logs(log_dir: Path) -> str:
    return '\n'.join(f'--- {p.name}\n{p.read_text(errors="replace")[-3000:]}'
                     for p in sorted(log_dir.glob('*.log')))


# --- end to end: a force pulse pushes the PID hover off target, and it recovers ---------------

FORCE_N = 0.08
# The pulse: a constant +F/2 (random_step with a degenerate range) plus a +-F/2 square wave of
# period 4 s phased to be positive on [1, 3) s: F on [1, 3) s of episode time, else 0 up to 5 s.
PULSE_START_S, PULSE_END_S, EPISODE_STEPS = 1.0, 3.0, 150
PULSE_PARAMS = {
    'models': ['bias', 'pulse'],
    'bias': {'model': 'random_step', 'axis': 'x', 'amplitude_range_n': [FORCE_N / 2] * 2,
             'hold_range_s': [100.0, 100.0]},
    'pulse': {'model': 'square', 'axis': 'x', 'amplitude_n': FORCE_N / 2, 'period_s': 4.0,
              'phase_rad': 1.5 * math.pi},
}


def fly(env: dict, context, log_dir: Path, sim: dict, ctrl: dict,
        disturbance_args: list[str] | None = None) -> LoopRecorder:
    """One controller episode against the simulator (and the disturbance node, if given its
    --ros-args), the installed executables as processes; returns what a recorder saw."""
    sim_cmd = [_executable('simulator')] + params_args(overrides={
        'initial_position_m': [0.0, 0.0, 1.0], **sim})
    ctrl_cmd = [_executable('controller')] + params_args(overrides={
        'target_position_m': [0.0, 0.0, 1.0], **ctrl})
    dist_cmds = [] if disturbance_args is None else [[_executable('disturbance')]
                                                     + disturbance_args]
    expected = ctrl['episode_steps'] + 1
    recorder = LoopRecorder(expected, with_disturbance=bool(dist_cmds), context=context)
    try:
        with node_processes([sim_cmd], env, log_dir):
            recorder.wait_until(lambda: recorder.odom_sub.get_publisher_count() > 0,
                                'no odom publisher (simulator)')
            with node_processes(dist_cmds, env, log_dir):
                # The simulator publishes an episode's first state once; the disturbance node
                # must be subscribed by then, so the controller starts only after it is seen.
                recorder.wait_until(lambda: not dist_cmds or (
                    recorder.wrench_sub.get_publisher_count() > 0
                    and recorder.count_subscribers('odom') >= 2),
                    'disturbance node not on the graph')
                with node_processes([ctrl_cmd], env, log_dir) as (ctrl_proc,):
                    spin([recorder], context=context, timeout_s=60.0)
                    status = ctrl_proc.wait(timeout=10.0)
    finally:
        recorder.destroy_node()
    assert status == 0 and recorder.done.done(), (
        f'controller status {status}; {len(recorder.odom)} odom, {len(recorder.wrench)} '
        f'wrench, {len(recorder.wind)} wind of {expected}\n{_logs(log_dir)}')
    return recorder


@pytest.mark.slow
def test_force_pulse_pushes_hover_off_target_then_it_recovers(ros_env, rclpy_context, tmp_path):
    params_file = tmp_path / 'disturbance.yaml'
    params_file.write_text(yaml.safe_dump({'disturbance': {'ros__parameters': PULSE_PARAMS}}))
    recorder = fly(ros_env, rclpy_context, tmp_path / 'logs', {'wait_for_disturbance': True},
                   {'reset_disturbance': True, 'episode_steps': EPISODE_STEPS, 'seed': 7},
                   params_args(params_file))

    odom, wrench, wind = (np.array(rows) for rows in (recorder.odom, recorder.wrench,
                                                      recorder.wind))
    # Exactly one wrench and one wind per state, stamped with it, in the world frame.
    assert list(wrench[:, 0]) == list(odom[:, 0]) == list(wind[:, 0])
    assert recorder.frames == {'world'}
    assert np.all(wind[:, 1:] == 0.0) and np.all(wrench[:, 2:] == 0.0)
    t = (odom[:, 0] - odom[0, 0]) * 1e-9
    x = odom[:, 1]
    on = (t > PULSE_START_S + 1e-6) & (t < PULSE_END_S - 1e-6)
    off = (t < PULSE_START_S - 1e-6) | (t > PULSE_END_S + 1e-6)
    np.testing.assert_allclose(wrench[on, 1], FORCE_N, atol=1e-12)
    np.testing.assert_allclose(wrench[off & (t < 5.0 - 1e-6), 1], 0.0, atol=1e-12)

    # Physics of the horizontal loop (PID gains kp, ki, kd in N/m, N/(m s), N s/m; m in kg):
    # m x'' + kd x' + kp x + ki int x = F. It is near critically damped (zeta =
    # kd / (2 sqrt(kp m)) ~ 0.96, omega = sqrt(kp / m) ~ 3.8 rad/s, settling ~4 / (zeta omega)
    # ~ 1.1 s), so within the 2 s pulse x settles toward the static offset F / kp = 0.2 m
    # (a = F / m ~ 3 m/s^2 would carry an unopposed vehicle ~6 m); a second-order step never
    # overshoots 2x, and the integral takes at most ki * pulse / kp = 25 % off it. After the
    # pulse the integral leaves a residual of at most 0.25 F / kp, unwinding slowly (ki / kp =
    # 0.125 / s), while the transient decays by e^(-zeta omega 2 s) ~ 1e-3 by the end.
    pid, vehicle = PidConfig(), SimConfig()
    kp, ki, kd = pid.kp_force[0], pid.ki_force[0], pid.kd_force[0]
    assert math.isclose(kd / (2 * math.sqrt(kp * vehicle.mass_kg)), 0.96, abs_tol=0.05)
    static_m = FORCE_N / kp
    residual_m = ki * static_m * (PULSE_END_S - PULSE_START_S) / kp
    before = t < PULSE_START_S
    assert np.max(np.abs(x[before])) < 1e-3, 'drifted in x with no force'
    peak = int(np.argmax(x))
    assert 0.5 * static_m < x[peak] < 2.0 * static_m, f'peak x {x[peak]:.4f} m'
    assert PULSE_START_S < t[peak] < PULSE_END_S + 0.5, f'peak at {t[peak]:.2f} s'
    assert np.all(x[on & (t > PULSE_START_S + 0.2)] > 0.0)
    assert abs(x[-1]) < residual_m + 0.1 * static_m, f'x {x[-1]:.4f} m at {t[-1]:.2f} s'
    assert abs(x[-1]) < 0.5 * x[peak]


@pytest.mark.slow
def test_without_disturbance_the_simulator_does_not_wait(ros_env, rclpy_context, tmp_path):
    recorder = fly(ros_env, rclpy_context, tmp_path / 'logs', {'wait_for_disturbance': False},
                   {'episode_steps': 60})
    odom = np.array(recorder.odom)
    assert odom.shape == (61, 4) and not recorder.wrench and not recorder.wind
    assert np.max(np.abs(odom[:, 1:] - [0.0, 0.0, 1.0])) < 0.05


# --- bad parameters: exit status 2 and one line naming the parameter --------------------------

@pytest.mark.parametrize('params, overrides, named', [
    (None, {'models': '[bogus]'}, "model='bogus'"),
    (None, {'models': '[gaussian]', 'gaussian.sigma_n': '[-0.1, 0.0, 0.0]'},
     'gaussian.sigma_n='),
    ({'models': ['gust'], 'gust': {'model': 'nope'}}, {}, "gust.model='nope'"),
    ({'models': ['sine'], 'sine': {'amplitud_n': 0.1}}, {}, 'sine.amplitud_n'),
    (None, {'ctrl_freq_hz': 0}, 'ctrl_freq_hz=0'),
])
def test_bad_parameters_exit_2_with_one_line(ros_env, tmp_path, params, overrides, named):
    files = []
    if params is not None:
        files.append(tmp_path / 'disturbance.yaml')
        files[0].write_text(yaml.safe_dump({'disturbance': {'ros__parameters': params}}))
    proc = subprocess.run([_executable('disturbance')] + params_args(*files, overrides=overrides),
                          env=ros_env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                          text=True, timeout=30)
    assert proc.returncode == 2, proc.stderr
    lines = [line for line in proc.stderr.splitlines() if not line.startswith(PYBULLET_BANNER)]
    assert len(lines) == 1 and '[ERROR]' in lines[0] and named in lines[0], proc.stderr
    assert 'Traceback' not in proc.stderr


# --- in process: one answer per new state, episode time, seeding ------------------------------

SEED = 3
NODE_PARAMS = [
    Parameter('seed', value=SEED),
    Parameter('models', value=['gaussian', 'sine_y', 'dryden']),
    Parameter('gaussian.sigma_n', value=[0.03, 0.0, 0.0]),
    Parameter('sine_y.model', value='sine'),
    Parameter('sine_y.axis', value='y'),
    Parameter('sine_y.amplitude_n', value=0.05),
    Parameter('sine_y.period_s', value=1.0),
]


class Driver(Node):
    """Plays the simulator: publishes odom states, calls disturbance/reset, collects replies."""

    def __init__(self, executor, **kwargs):
        super().__init__('driver', **kwargs)
        self.executor_ = executor
        self.tick = TICKS  # a first state one period in, as the simulator's reset makes it
        self.replies: dict[str, list] = {'wrench': [], 'wind': []}
        self.odom_pub = self.create_publisher(Odometry, 'odom', LOOP_QOS)
        self.create_subscription(WrenchStamped, 'disturbance/wrench', lambda m: self.replies[
            'wrench'].append(m), LOOP_QOS)
        self.create_subscription(Vector3Stamped, 'disturbance/wind', lambda m: self.replies[
            'wind'].append(m), LOOP_QOS)
        self.reset_client = self.create_client(SetParameters, 'disturbance/reset')

    def spin_until(self, ok, timeout_s: float = 5.0) -> bool:
        deadline = time.monotonic() + timeout_s
        while not ok() and time.monotonic() < deadline:
            self.executor_.spin_once(timeout_sec=0.02)
        return ok()

    def connect(self) -> None:
        assert self.spin_until(lambda: self.odom_pub.get_subscription_count() > 0
                               and self.count_publishers('disturbance/wrench') > 0
                               and self.count_publishers('disturbance/wind') > 0
                               and self.reset_client.service_is_ready()), (
            'the disturbance node did not connect')

    def reset(self, **values):
        request = SetParameters.Request(parameters=[parameter(k, v) for k, v in values.items()])
        future = self.reset_client.call_async(request)
        assert self.spin_until(future.done), 'disturbance/reset did not answer'
        return future.result().results[0]

    def publish(self, tick: int) -> Odometry:
        msg = Odometry()
        msg.header.stamp = ticks_to_stamp(tick, PYB_HZ)
        msg.header.frame_id = 'world'
        msg.pose.pose.position.z = 1.0
        msg.pose.pose.orientation.w = 1.0
        msg.twist.twist.linear.x = 0.3
        self.odom_pub.publish(msg)
        return msg

    def episode(self, steps: int) -> tuple[np.ndarray, np.ndarray]:
        """``steps`` states one control period apart, each answered before the next (a reset
        in between takes one period too, as the simulator's does)."""
        start = len(self.replies['wrench'])
        for _ in range(steps):
            stamp = stamp_ns(self.publish(self.tick).header.stamp)
            n = len(self.replies['wrench']) + 1
            assert self.spin_until(lambda: len(self.replies['wrench']) >= n
                                   and len(self.replies['wind']) >= n), (
                f'no wrench and wind for the state at {stamp} ns')
            assert {stamp_ns(self.replies[k][-1].header.stamp) for k in self.replies} == {stamp}
            self.tick += TICKS
        wrench = [(m.wrench.force.x, m.wrench.force.y, m.wrench.force.z, m.wrench.torque.x,
                   m.wrench.torque.y, m.wrench.torque.z) for m in self.replies['wrench'][start:]]
        wind = [(m.vector.x, m.vector.y, m.vector.z) for m in self.replies['wind'][start:]]
        return np.array(wrench), np.array(wind)


@pytest.fixture
def driver(rclpy_context):
    executor = SingleThreadedExecutor(context=rclpy_context)
    node = DisturbanceNode(context=rclpy_context, parameter_overrides=NODE_PARAMS)
    drv = Driver(executor, context=rclpy_context)
    executor.add_node(node)
    executor.add_node(drv)
    drv.connect()
    yield node, drv
    executor.shutdown()
    drv.destroy_node()
    node.destroy_node()


def test_same_seed_same_series_other_episode_differs(driver):
    node, drv = driver
    steps = 40
    drv.tick = 5 * TICKS                      # sim time does not start at zero
    first_wrench, first_wind = drv.episode(steps)   # no reset yet: as reset(seed, episode 0)
    assert drv.reset(seed=SEED, episode=0).successful
    again_wrench, again_wind = drv.episode(steps)
    assert drv.reset(seed=SEED, episode=1).successful
    other_wrench, other_wind = drv.episode(steps)

    np.testing.assert_array_equal(again_wrench, first_wrench)
    np.testing.assert_array_equal(again_wind, first_wind)
    # Bit for bit what the ROS-free core gives for (seed, episode 0) at t = k dt.
    _, spec = parse_ros_parameters({p.name: p.value for p in NODE_PARAMS})
    core = build_disturbance(spec, DT)
    core.reset(episode_seed(SEED, 0))
    state = DisturbanceInput(np.array([0.0, 0.0, 1.0]), np.array([0.3, 0.0, 0.0]))
    expected = np.array([np.concatenate(core.step(k * DT, state)) for k in range(steps)])
    np.testing.assert_array_equal(first_wrench[:, :3], expected[:, :3])
    np.testing.assert_array_equal(first_wind, expected[:, 3:])
    assert np.all(first_wrench[:, 3:] == 0.0)
    # The stochastic parts (gaussian force x, Dryden wind) change with the episode ...
    assert np.all(other_wrench[:, 0] != first_wrench[:, 0])
    assert np.all(np.any(other_wind != first_wind, axis=1)[1:])
    # ... the deterministic sine restarts at episode time 0 (t_s = k dt).
    k = np.arange(steps)
    for series in (first_wrench, again_wrench, other_wrench):
        np.testing.assert_allclose(series[:, 1], 0.05 * np.sin(2 * np.pi * k * DT / 1.0),
                                   atol=1e-12)
    assert np.all(first_wrench[:, 2:] == 0.0)
    assert np.std(first_wrench[:, 0]) > 0.01 and np.std(first_wind[:, 0]) > 0.0


def test_one_reply_per_new_state_only(driver):
    node, drv = driver
    drv.tick = 10 * TICKS
    drv.episode(3)
    before = len(drv.replies['wrench'])
    drv.publish(drv.tick - TICKS)             # the same state again
    drv.publish(drv.tick - 2 * TICKS)         # an older one
    drv.spin_until(lambda: False, timeout_s=0.3)
    assert len(drv.replies['wrench']) == len(drv.replies['wind']) == before
    assert {m.header.frame_id for m in drv.replies['wrench'] + drv.replies['wind']} == {'world'}


def test_reset_rejects_bad_requests_and_parameter_changes_apply_at_reset(driver):
    node, drv = driver
    result = drv.reset(seed=SEED, episode=0, position_m=[0.0, 0.0, 1.0])
    assert not result.successful and 'position_m' in result.reason
    result = drv.reset(seed=SEED, episode=-1)
    assert not result.successful and 'episode' in result.reason

    bad = node.set_parameters([Parameter('gaussian.sigma_n', value=[-1.0, 0.0, 0.0])])[0]
    assert not bad.successful and 'gaussian.sigma_n=' in bad.reason
    bad = node.set_parameters([Parameter('models', value=['gaussian', 'nope'])])[0]
    assert not bad.successful and "'nope'" in bad.reason

    assert drv.reset(seed=SEED, episode=0).successful
    before, _ = drv.episode(5)
    assert node.set_parameters([Parameter('sine_y.amplitude_n', value=0.1)])[0].successful
    during, _ = drv.episode(5)                # the episode keeps the models it started with
    assert drv.reset(seed=SEED, episode=0).successful
    after, _ = drv.episode(5)
    k = np.arange(5)
    np.testing.assert_allclose(during[:, 1], 0.05 * np.sin(2 * np.pi * (k + 5) * DT),
                               atol=1e-12)
    np.testing.assert_allclose(after[:, 1], 2 * before[:, 1], atol=1e-12)
    np.testing.assert_array_equal(after[:, 0], before[:, 0])
