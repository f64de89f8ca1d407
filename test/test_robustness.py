"""The robustness table: its conditions, the PID flown through the hover env being the PID,
a trained policy's cells being its evaluation, and the command's files and errors."""

from __future__ import annotations

import dataclasses
import subprocess
import sys

import numpy as np
import pytest

from quad_rl.disturbances import build_disturbance
from quad_rl.disturbances.params import parse_ros_parameters
from quad_rl.learning.evaluation import evaluate, in_process_env
from quad_rl.sim.flight import fly
from quad_rl.sim.physics import QuadrotorSim, SimConfig
from quad_rl.control.pid_control import CascadedPid
from quad_rl.learning.robustness import CONDITIONS, FIRST_SEED, pid_flyer
from quad_rl.learning.train_config import TrainConfig, load_train_config
from quad_rl.learning.training import train


def test_the_conditions_are_the_table_and_each_builds():
    names = [name for name, _ in CONDITIONS]
    assert len(set(names)) == len(names) == 23 and names[0] == 'none'
    for model in ('sine', 'square', 'random_step', 'gaussian'):
        for axis in ('x', 'y'):
            weak, strong = (dict(CONDITIONS)[f'{model}_{axis}_{s}'][model]
                            for s in ('weak', 'strong'))
            size = {k: np.abs(v).max() for k, v in weak.items() if k != 'axis'}
            assert {k: np.abs(v).max() for k, v in strong.items() if k != 'axis'} == \
                pytest.approx({k: 2 * v for k, v in size.items()})
            if model == 'gaussian':  # on that horizontal axis only
                other = 1 if axis == 'x' else 0
                assert strong['sigma_n'][other] == 0.0 and strong['sigma_n'][2] == 0.0
            else:
                assert strong['axis'] == axis
    for name, params in CONDITIONS[1:]:
        model = build_disturbance(parse_ros_parameters(params)[1], 1 / 30)
        model.reset(1)
        assert model is not None, name


def test_the_pid_flown_through_the_hover_env_is_the_pid():
    """Its rotor speeds reach the simulator as it computes them: the flight equals the PID
    flying the simulator directly from the same start, to the last bit."""
    cfg = TrainConfig()
    pid = pid_flyer(cfg)
    env = pid.make_env({})
    try:
        positions = []
        env.reset(seed=FIRST_SEED)
        start = env.sim.state.position_m.copy()
        pid.on_reset()
        for _ in range(env.task.max_steps):
            _, _, terminated, truncated, _ = env.step(pid.act(env, None))
            positions.append(env.sim.state.position_m.copy())
            if terminated or truncated:
                break
    finally:
        env.close()
    task, sim_cfg, _ = cfg.configs()
    sim = QuadrotorSim(sim_cfg)
    try:  # the default simulator draws no start noise: its seed does not enter
        direct = fly(sim, CascadedPid(sim=sim_cfg), len(positions), seed=0, position_m=start)
    finally:
        sim.close()
    assert pid.name == 'pid' and len(positions) == env.task.max_steps  # it hovers, no crash
    assert np.array_equal(np.array(positions), direct[1:])
    assert np.linalg.norm(positions[-1] - np.asarray(task.target_position_m)) < 0.05


def test_a_recipe_s_domain_randomization_trains_but_is_not_flown_by_the_table():
    cfg = TrainConfig(sim={'mass_randomization': 0.2, 'thrust_randomization': 0.1})
    trained, flown = in_process_env(cfg), pid_flyer(cfg).make_env({})
    try:
        for env in (trained, flown):
            env.reset(seed=FIRST_SEED)
        assert trained.sim.mass_kg != SimConfig().mass_kg
        assert not np.array_equal(trained.sim.rotor_scale, np.ones(4))
        assert flown.sim.mass_kg == SimConfig().mass_kg
        assert np.array_equal(flown.sim.rotor_scale, np.ones(4))
    finally:
        trained.close()
        flown.close()


@pytest.mark.slow
def test_a_policy_and_the_pid_through_the_command(tmp_path):
    cfg = TrainConfig(graph='in-process', total_timesteps=256, n_envs=1, eval_seeds=[10000],
                      hyperparameters={'n_steps': 128, 'batch_size': 64})
    run = train(cfg, tmp_path, progress=False)
    out = tmp_path / 'table'
    proc = subprocess.run([sys.executable, '-m', 'quad_rl.cli', 'robustness', str(run),
                           '--pid', '--seeds', '1', '--out', str(out)],
                          capture_output=True, text=True, timeout=300)
    assert proc.returncode == 0, proc.stderr[-2000:]
    lines = (out / 'robustness.csv').read_text().splitlines()
    assert len(lines) == 1 + 2 * len(CONDITIONS)
    table = (out / 'robustness.md').read_text()
    assert table.count('\n| ') == 1 + len(CONDITIONS) and f'| {run.name} | pid |' in table
    assert (out / 'robustness.png').read_bytes()[:4] == b'\x89PNG'
    # a policy's cell is its evaluation under that condition from those starts
    rows = {(r.split(',')[0], r.split(',')[1]): r.split(',') for r in lines[1:]}
    header = lines[0].split(',')
    stored_cfg = load_train_config(run / 'config.yaml')
    for condition in ('none', 'dryden_light_gust'):
        stored = rows[(run.name, condition)]
        result = evaluate(run / 'final.zip', dataclasses.replace(
            stored_cfg, disturbance=dict(CONDITIONS)[condition]), [FIRST_SEED],
            vecnorm_path=run / 'final_vecnormalize.pkl')
        assert float(stored[header.index('distance_m')]) == result['mean_distance_last_5s_m']
        assert int(stored[header.index('crashes')]) == result['crashes']


@pytest.mark.parametrize('args, message', [
    ([], 'runs=[] is invalid: expected at least one run folder or --pid'),
    (['--pid', '--seeds', '0'], 'seeds=0 is invalid'),
    (['nowhere'], "run='nowhere' is invalid: expected a training run folder"),
])
def test_bad_input_is_one_line_and_writes_nothing(args, message, tmp_path):
    proc = subprocess.run([sys.executable, '-m', 'quad_rl.cli', 'robustness', *args,
                           '--out', str(tmp_path / 'out')], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 2 and message in proc.stderr, proc.stderr
    assert len(proc.stderr.strip().splitlines()) == 1
    assert not (tmp_path / 'out').exists()
