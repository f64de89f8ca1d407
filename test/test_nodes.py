"""The simulator and controller nodes over real topics, in an isolated domain."""

from __future__ import annotations

import subprocess
import time

import numpy as np
import pytest
from builtin_interfaces.msg import Time
from nav_msgs.msg import Odometry
from rcl_interfaces.srv import SetParameters
from sensor_msgs.msg import JointState

from quad_rl.config import episode_seed, load_ros_yaml
from quad_rl.sim.flight import fly
from quad_rl.paths import share_dir
from quad_rl.ros.graph import fly_over_topics, node_executable
from quad_rl.ros.protocol import LOOP_QOS, parameter, rotor_message, stamp_ns
from quad_rl.sim.physics import RPM_TO_RAD_S, QuadrotorSim, SimConfig
from quad_rl.control.pid_control import CascadedPid, PidConfig


@pytest.mark.parametrize('name', ['simulator', 'controller', 'disturbance', 'reward',
                                  'learner', 'recorder', 'replay', 'quad-rl'])
def test_ros2_run_executables_are_installed(name):
    path = node_executable(name)
    assert path.parent.parts[-2:] == ('lib', 'quad_rl') and path.stat().st_mode & 0o111


@pytest.mark.slow
def test_nodes_run_from_their_parameter_files_and_fly_an_episode(ros_env):
    config = share_dir() / 'config'
    sim = subprocess.Popen([str(node_executable('simulator')), '--ros-args', '--params-file',
                            str(config / 'simulator.yaml')], env=ros_env,
                           stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        ctrl = subprocess.run([str(node_executable('controller')), '--ros-args', '--params-file',
                               str(config / 'controller.yaml'), '-p', 'episode_steps:=30'],
                              env=ros_env, capture_output=True, text=True, timeout=60)
    finally:
        sim.terminate()
        _, sim_err = sim.communicate(timeout=10)
    assert ctrl.returncode == 0, ctrl.stderr
    assert 'episode 0 done after 30 steps' in ctrl.stderr
    assert 'simulator ready: 240 Hz physics, 30 Hz control' in sim_err


@pytest.mark.slow
def test_pid_over_topics_reaches_the_target_within_2cm_after_3s(
        ros_env, ros_namespace, tmp_path):
    traj, _ = fly_over_topics({'initial_position_m': [0.0, 0.0, 0.1]},
                              {'target_position_m': [0.0, 0.0, 1.0], 'episode_steps': 120},
                              log_dir=tmp_path, namespace=ros_namespace)
    t = traj[:, 0] - traj[0, 0]
    error = np.linalg.norm(traj[:, 1:] - [0.0, 0.0, 1.0], axis=1)
    assert len(traj) == 121 and error[0] == pytest.approx(0.9)
    assert np.all(error[t >= 3.0 - 1e-9] < 0.02)


def in_process_twin(sim_params: dict, episodes: int, steps: int) -> np.ndarray:
    sim = QuadrotorSim(SimConfig(**sim_params))
    pid = CascadedPid(PidConfig(), sim.cfg)
    return np.concatenate([fly(sim, pid, steps, seed=episode_seed(0, ep))
                           for ep in range(episodes)])


@pytest.mark.slow
@pytest.mark.parametrize('composed', [False, True], ids=['multi-process', 'composed'])
def test_flight_over_topics_matches_the_in_process_flight(ros_env, ros_namespace, tmp_path,
                                                          composed):
    # Random starts and two episodes, so seeding and the reset protocol are covered too.
    sim_params = {'initial_position_m': [0.0, 0.0, 0.8], 'initial_position_noise_m': 0.3}
    traj, _ = fly_over_topics(sim_params, {'episodes': 2, 'episode_steps': 90},
                              composed=composed, log_dir=tmp_path, namespace=ros_namespace)
    twin = in_process_twin(sim_params, episodes=2, steps=90)
    assert traj.shape == (2 * 91, 4)
    assert not np.allclose(twin[0], twin[91])  # the episodes start apart
    assert np.max(np.abs(traj[:, 1:] - twin)) <= 1e-9
    # Sim time moves on by one control period per step and per reset, never back.
    assert np.allclose(np.diff(traj[:, 0]), 1 / 30, atol=1e-9)


@pytest.mark.slow
@pytest.mark.parametrize('composed', [False, True], ids=['multi-process', 'composed'])
def test_a_fleet_flown_over_topics_is_each_vehicle_flown_alone(ros_env, ros_namespace, tmp_path,
                                                               composed):
    # The controller flies the 3 vehicles of a fleet simulator (vehicles 2..4 of a graph) on
    # one command per step: vehicle n flies as the one-vehicle flight with seed 5 + n does.
    sim_params = {'initial_position_m': [0.0, 0.0, 0.8], 'initial_position_noise_m': 0.3}
    traj, _ = fly_over_topics(sim_params, {'episodes': 2, 'episode_steps': 45, 'seed': 5,
                                           'fleet_vehicles': 3, 'first_vehicle': 2},
                              composed=composed, log_dir=tmp_path, namespace=ros_namespace)
    assert traj.shape == (2 * 46, 1 + 3 * 3)
    sim = QuadrotorSim(SimConfig(**sim_params))
    pid = CascadedPid(PidConfig(), sim.cfg)
    for i, n in enumerate(range(2, 5)):
        alone = np.concatenate([fly(sim, pid, 45, seed=episode_seed(5 + n, ep))
                                for ep in range(2)])
        assert np.array_equal(traj[:, 1 + 3 * i:4 + 3 * i], alone), n
    assert not np.allclose(traj[0, 1:4], traj[0, 4:7])  # the vehicles start apart
    assert np.allclose(np.diff(traj[:, 0]), 1 / 30, atol=1e-9)


@pytest.mark.parametrize('param, value', [('mass_kg', '-0.027'), ('ctrl_freq_hz', '7'),
                                          ('kf', 'nan')])
def test_a_bad_parameter_is_a_one_line_error_and_exit_status_2(ros_env, param, value):
    proc = subprocess.run([str(node_executable('simulator')), '--ros-args', '-p',
                           f'{param}:={value}'], env=ros_env, capture_output=True, text=True,
                          timeout=30)
    errors = [line for line in proc.stderr.splitlines() if 'ERROR' in line]
    assert proc.returncode == 2
    assert len(errors) == 1 and 'is invalid' in errors[0], proc.stderr
    assert ('pyb_freq_hz' if param == 'ctrl_freq_hz' else param) in errors[0]
    assert 'Traceback' not in proc.stderr


@pytest.mark.parametrize('name', ['simulator', 'controller', 'disturbance', 'reward'])
def test_shipped_parameter_files_reach_the_node_in_any_namespace(name):
    path = share_dir() / 'config' / f'{name}.yaml'
    values = load_ros_yaml(path, name)
    assert values and all(load_ros_yaml(path, f'{ns}/{name}') == values
                          for ns in ('/quad_0', '/a/b'))


def test_a_namespaced_node_exits_2_on_a_bad_value_in_its_file_and_warns_of_a_bare_one(
        ros_env, tmp_path):
    shipped = (share_dir() / 'config' / 'simulator.yaml').read_text()
    assert shipped.count('\n/**/simulator:\n') == 1
    bad = tmp_path / 'bad.yaml'
    bad.write_text(shipped.replace('ctrl_freq_hz: 30', 'ctrl_freq_hz: 7'))
    assert load_ros_yaml(bad, '/quad_0/simulator')['ctrl_freq_hz'] == 7  # the CLI's view
    proc = subprocess.run([str(node_executable('simulator')), '--ros-args', '--params-file',
                           str(bad), '-r', '__ns:=/quad_0'], env=ros_env, capture_output=True,
                          text=True, timeout=30)
    errors = [line for line in proc.stderr.splitlines() if 'ERROR' in line]
    assert proc.returncode == 2 and len(errors) == 1, proc.stderr
    assert 'ctrl_freq_hz' in errors[0] and 'pyb_freq_hz' in errors[0]
    # The old bare form reaches /simulator only: rcl ignores it under /quad_0, the node says so.
    bare = tmp_path / 'bare.yaml'
    bare.write_text(shipped.replace('\n/**/simulator:\n', '\nsimulator:\n'))
    assert load_ros_yaml(bare, '/quad_0/simulator') == {}
    proc = subprocess.Popen([str(node_executable('simulator')), '--ros-args', '--params-file',
                             str(bare), '-r', '__ns:=/quad_0'], env=ros_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        line = next(line for line in proc.stderr if 'WARN' in line or 'ERROR' in line)
    finally:
        proc.terminate()
        proc.communicate(timeout=10)
    assert "section 'simulator' does not apply to /quad_0/simulator" in line
    assert '/**/simulator' in line
    # A file with a section per namespace is not warned of: one of them applies.
    (tmp_path / 'each.yaml').write_text('/quad_1/simulator: {ros__parameters: {drag: true}}\n'
                                        '/quad_0/simulator: {ros__parameters: {drag: true}}\n')
    proc = subprocess.Popen([str(node_executable('simulator')), '--ros-args', '--params-file',
                             str(tmp_path / 'each.yaml'), '-r', '__ns:=/quad_0'], env=ros_env,
                            stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    try:
        lines = [next(proc.stderr)]  # "simulator ready"; a warning would come right after it
        time.sleep(0.5)
    finally:
        proc.terminate()
        lines += proc.communicate(timeout=10)[1].splitlines()
    assert 'simulator ready' in lines[0] and not any('WARN' in line for line in lines), lines


def test_simulator_rejects_bad_commands_and_keeps_stepping(rclpy_context):
    from quad_rl.ros.runtime import spin
    from quad_rl.ros.nodes.simulator import SimulatorNode

    sim = SimulatorNode(context=rclpy_context)
    client_node = sim.create_client(SetParameters, 'reset')
    states: list[Odometry] = []
    sim.create_subscription(Odometry, 'odom', states.append, LOOP_QOS)
    cmd_pub = sim.create_publisher(JointState, 'rotor_cmd', LOOP_QOS)

    def wait_for(n: int, timeout_s: float = 5.0) -> None:
        """Until there are ``n`` states, for at most ``timeout_s``."""
        deadline = time.monotonic() + timeout_s
        while len(states) < n and time.monotonic() < deadline:
            spin([sim], context=rclpy_context, timeout_s=0.05)

    def no_step() -> None:
        """Give a state that must not come 1.5 s: a step answers in ~1 ms, and the good
        command at the end shows the node was listening all along."""
        wait_for(2, timeout_s=1.5)

    future = client_node.call_async(SetParameters.Request(parameters=[parameter('seed', 1)]))
    wait_for(1)
    assert future.done() and future.result().results[0].successful and len(states) == 1, (
        f'the reset was not answered with one state ({len(states)} states)')
    stamp = states[-1].header.stamp
    for bad in ([float('nan')] * 4, [-100.0] * 4, [1.0] * 3):
        msg = rotor_message(np.zeros(4), stamp)
        msg.velocity = bad
        cmd_pub.publish(msg)
        no_step()
        assert len(states) == 1, f'the command {bad} stepped'  # rejected: no step
    hover = np.full(4, SimConfig().hover_rpm * RPM_TO_RAD_S)
    early = rotor_message(hover, Time(sec=stamp.sec, nanosec=stamp.nanosec + 1))
    cmd_pub.publish(early)
    no_step()
    assert len(states) == 1, 'the early command stepped'
    cmd_pub.publish(rotor_message(hover, stamp))
    wait_for(2)
    assert len(states) == 2, 'the good command did not step'
    assert stamp_ns(states[1].header.stamp) - stamp_ns(stamp) == 1_000_000_000 // 30
    sim.destroy_node()
