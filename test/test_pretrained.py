"""The shipped pretrained policies: each one's model card says what it flies (recomputed here),
``quad-rl fly --policy`` flies it over the graph exactly as the same ONNX policy flies in
process, and ``--view`` serves the flight to Foxglove at real time."""

from __future__ import annotations

import subprocess
import sys
import time

import numpy as np
import pytest

from foxglove_client import FoxgloveClient
from quad_rl.config import episode_seed, load_ros_yaml, split_params
from quad_rl.paths import config_dir
from quad_rl.control.pilot import OnnxPilot, read_sidecar
from quad_rl.learning.pretrained import POLICIES, POLICIES_DIR, model_card, policy_onnx
from quad_rl.learning.robustness import still_air_summary


def quad_rl(*args: str, env: dict, timeout_s: float = 180.0) -> subprocess.CompletedProcess:
    return subprocess.run([sys.executable, '-m', 'quad_rl.cli', *args], env=env,
                          capture_output=True, text=True, timeout=timeout_s)


@pytest.mark.parametrize('name', sorted(POLICIES))
def test_a_shipped_policy_flies_as_its_model_card_says(name):
    onnx = policy_onnx(name)
    meta = read_sidecar(onnx)
    assert meta['onnx'] == onnx.name and meta['algo'] == 'ppo'
    card = model_card(name).read_text()
    assert POLICIES[name] in card and f'quad-rl fly --policy {name}' in card
    # The evaluation line is what the file flies now, recomputed, not a number kept.
    assert still_air_summary(onnx) in card
    assert sorted(p.name for p in POLICIES_DIR.iterdir()) == sorted(
        f'{n}.{ext}' for n in POLICIES for ext in ('json', 'md', 'onnx'))


def test_the_robust_policy_observes_the_error_integral_and_the_hover_one_does_not():
    assert read_sidecar(policy_onnx('robust'))['task']['error_integral_clip_m_s'] == 1.0
    assert read_sidecar(policy_onnx('hover'))['task']['error_integral_clip_m_s'] == 0.0


def simulator_config():
    from quad_rl.sim.physics import SimConfig
    from quad_rl.ros.nodes.simulator import SimulatorNodeConfig
    sim, _ = split_params(load_ros_yaml(config_dir() / 'simulator.yaml', 'simulator'),
                          (SimConfig, SimulatorNodeConfig), 'simulator')
    return sim


@pytest.mark.slow
def test_fly_policy_flies_the_shipped_policy_over_the_graph_as_in_process(ros_env, tmp_path):
    from quad_rl.sim.flight import fly
    from quad_rl.sim.physics import QuadrotorSim
    out = tmp_path / 'fly'
    done = quad_rl('fly', '--policy', 'hover', '--episodes', '2', '--seed', '3', '--out',
                   str(out), env=ros_env)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert 'flying the pretrained hover policy (PPO, ONNX)' in done.stdout
    traj = np.loadtxt(out / 'flight.csv', delimiter=',', skiprows=1)
    pilot = OnnxPilot(policy_onnx('hover'))
    twins = [fly(QuadrotorSim(simulator_config()), pilot, 240, seed=episode_seed(3, k))
             for k in range(2)]
    assert traj.shape == (2 * 241, 4)
    assert np.max(np.abs(traj[:, 1:] - np.concatenate(twins))) <= 1e-6
    report = (out / 'report.md').read_text()
    # The report's metric is the evaluation's: the mean distance over the last 150 states.
    for k, twin in enumerate(twins):
        tail = np.mean(np.linalg.norm(twin[-150:] - [0.0, 0.0, 1.0], axis=1))
        assert f'{tail:.4f} |' in report.splitlines()[6 + k]
    assert (out / 'flight.png').stat().st_size > 10000


@pytest.mark.slow
def test_fly_fleet_size_flies_each_vehicle_as_one_flown_alone_and_reports_each(
        ros_env, tmp_path):
    from quad_rl.sim.flight import fly
    from quad_rl.sim.physics import QuadrotorSim
    out = tmp_path / 'fly'
    done = quad_rl('fly', '--policy', 'hover', '--fleet-size', '2', '--seed', '3',
                   '--composed', '--out', str(out), env=ros_env)
    assert done.returncode == 0, done.stdout[-2000:] + done.stderr[-2000:]
    assert 'on a fleet of 2 (/fleet_0)' in done.stdout
    header = (out / 'flight.csv').read_text().splitlines()[0]
    assert header.split(',')[:5] == ['t_s', 'quad_0_x_m', 'quad_0_y_m', 'quad_0_z_m',
                                     'quad_1_x_m']
    traj = np.loadtxt(out / 'flight.csv', delimiter=',', skiprows=1)
    assert traj.shape == (241, 7)
    report = (out / 'report.md').read_text().splitlines()
    pilot = OnnxPilot(policy_onnx('hover'))
    for n in range(2):
        alone = fly(QuadrotorSim(simulator_config()), pilot, 240, seed=episode_seed(3 + n, 0))
        assert np.array_equal(traj[:, 1 + 3 * n:4 + 3 * n], alone)
        tail = np.mean(np.linalg.norm(alone[-150:] - [0.0, 0.0, 1.0], axis=1))
        assert report[6 + n].startswith(f'| 0 | quad_{n} |') and f'{tail:.4f} |' in report[6 + n]


def test_an_unknown_policy_is_one_line_and_writes_nothing(ros_env, tmp_path):
    done = quad_rl('fly', '--policy', 'hoverr', '--out', str(tmp_path / 'fly'), env=ros_env)
    assert done.returncode == 2
    assert done.stderr.strip().splitlines() == [
        "quad-rl fly: error: policy='hoverr' is invalid: expected one of hover, robust or a "
        'policy.onnx of quad-rl export']
    assert not (tmp_path / 'fly').exists()


def free_port() -> int:
    import socket
    with socket.socket() as s:
        s.bind(('127.0.0.1', 0))
        return s.getsockname()[1]


@pytest.mark.slow
def test_fly_view_serves_the_flight_to_foxglove_at_real_time(ros_env, tmp_path):
    from quad_rl.cdr import decode_odometry
    port = free_port()
    out = tmp_path / 'fly'
    proc = subprocess.Popen([sys.executable, '-m', 'quad_rl.cli', 'fly', '--policy', 'robust',
                             '--view', '--port', str(port), '--out', str(out)], env=ros_env,
                            stdout=subprocess.PIPE, stderr=subprocess.STDOUT, text=True)
    try:
        deadline = time.monotonic() + 60.0
        client = None
        while client is None:
            assert proc.poll() is None and time.monotonic() < deadline, 'no viewer to join'
            try:
                client = FoxgloveClient('127.0.0.1', port)
            except OSError:
                time.sleep(0.2)
        while not any(c['topic'] == '/odom' for c in client.channels.values()):
            client.next_message()
        client.subscribe(['/odom'])
        arrivals = []  # (wall s, sim s) of each odom the client gets
        while len(arrivals) < 2 or arrivals[-1][1] - arrivals[0][1] < 2.0:
            kind, message = client.next_message()
            if kind == 'data':
                arrivals.append((time.monotonic(), decode_odometry(message[2])[0] * 1e-9))
        client.close()
        output, _ = proc.communicate(timeout=60.0)
    finally:
        if proc.poll() is None:
            proc.kill()
            proc.wait()
    assert proc.returncode == 0, output[-3000:]
    assert f'ws://127.0.0.1:{port}' in output
    # Paced at real time: 2 s of sim time take at least ~2 s of wall time (unpaced, the
    # loop flies an 8 s episode in well under a second).
    wall, sim = arrivals[-1][0] - arrivals[0][0], arrivals[-1][1] - arrivals[0][1]
    assert wall >= 0.9 * sim, (wall, sim)
    assert (out / 'report.md').exists()


def test_a_parameter_set_between_episodes_keeps_the_policy_flying(rclpy_context):
    from rclpy.parameter import Parameter
    from quad_rl.ros.nodes.controller import ControllerNode
    node = ControllerNode(context=rclpy_context, parameter_overrides=[
        Parameter('policy_onnx', value=str(policy_onnx('hover')))])
    try:
        assert node.set_parameters([Parameter('target_position_m',
                                              value=[0.0, 0.0, 1.5])])[0].successful
        node._start_episode()  # where the changed parameters are taken up
        assert [type(pilot) for pilot in node.pilots] == [OnnxPilot]
    finally:
        node.destroy_node()
