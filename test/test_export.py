"""Deployment without SB3: ``quad-rl export`` writes the final policy as ONNX with the
normalization folded in, onnxruntime's actions are SB3's, and the controller node flies it."""

from __future__ import annotations

import json
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

from quad_rl.config import ConfigError, episode_seed
from quad_rl.learning.export import export_onnx, onnx_deviation, recorded_observations
from quad_rl.sim.physics import QuadrotorSim, SimConfig
from quad_rl.learning.train_config import TrainConfig
from quad_rl.learning.training import train

HYPER = {'ppo': {'n_steps': 128, 'batch_size': 64},
         'sac': {'learning_starts': 100, 'batch_size': 32, 'buffer_size': 2000}}
STEPS = {'ppo': 512, 'sac': 256}
TASK = {'episode_s': 2.0, 'action_scale': 0.15, 'action_history_steps': 2,
        'error_integral_clip_m_s': 0.5}


def trained(root: Path, algo: str) -> Path:
    cfg = TrainConfig(algo=algo, graph='in-process', total_timesteps=STEPS[algo],
                      eval_seeds=[10000], task=TASK, hyperparameters=HYPER[algo])
    cfg.validate()
    return train(cfg, root, run_dir=root / algo, progress=False)


@pytest.fixture(scope='module')
def ppo_run(tmp_path_factory) -> Path:
    return trained(tmp_path_factory.mktemp('export'), 'ppo')


@pytest.mark.parametrize('algo', ['ppo', 'sac'])
def test_onnx_actions_are_sb3_actions_on_1000_recorded_observations(
        ppo_run, tmp_path, algo):
    run = ppo_run if algo == 'ppo' else trained(tmp_path, algo)
    onnx, sidecar = export_onnx(run)
    assert (onnx, sidecar) == (run / 'policy.onnx', run / 'policy.json')
    observations = recorded_observations(run, 1000)
    assert observations.shape == (1000, 12 + 4 * 2 + 3)
    assert len(np.unique(observations, axis=0)) > 900
    # float32 inference by two libraries: the same operations, summed in another order.
    assert onnx_deviation(run, onnx, observations) <= 1e-5
    meta = json.loads(sidecar.read_text())
    assert meta['algo'] == algo and meta['control_rate_hz'] == 30
    assert meta['action']['action_scale'] == 0.15
    assert meta['action']['hover_rpm'] == pytest.approx(SimConfig().hover_rpm)
    assert [e['slice'] for e in meta['observation']['layout']] == [
        [0, 3], [3, 6], [6, 9], [9, 12], [12, 20], [20, 23]]
    assert meta['observation']['normalization']['folded_in']


def test_the_onnx_pilot_flies_without_torch_or_sb3(ppo_run):
    onnx, _ = export_onnx(ppo_run, ppo_run / 'deploy' / 'hover.onnx')
    code = ('import sys; from quad_rl.sim.flight import fly; from quad_rl.sim.physics import '
            'QuadrotorSim, SimConfig; from quad_rl.control.pilot import OnnxPilot; '
            f'p = fly(QuadrotorSim(SimConfig()), OnnxPilot({str(onnx)!r}), 30, seed=1); '
            "print(p.shape, [m for m in ('torch', 'stable_baselines3') if m in sys.modules])")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         timeout=120)
    assert out.returncode == 0, out.stderr[-2000:]
    assert out.stdout.strip() == '(31, 3) []'


def test_a_run_folder_without_a_policy_is_a_one_line_error(tmp_path):
    with pytest.raises(ConfigError) as err:
        export_onnx(tmp_path)
    assert str(tmp_path) in str(err.value) and 'final.zip' in str(err.value)
    assert not (tmp_path / 'policy.onnx').exists()


@pytest.mark.slow
def test_the_controller_node_flies_the_onnx_policy_like_sb3_in_process(
        ros_env, ros_namespace, ppo_run, tmp_path):
    from quad_rl.sim.flight import fly
    from quad_rl.control.pilot import PolicyPilot
    from quad_rl.ros.graph import fly_over_topics
    onnx, _ = export_onnx(ppo_run)
    sim_params = {'initial_position_m': [0.0, 0.0, 1.0], 'initial_position_noise_m': 0.2}
    traj, _ = fly_over_topics(sim_params, {'policy_onnx': str(onnx), 'episode_steps': 30},
                              namespace=ros_namespace, log_dir=tmp_path / 'logs')
    twin = fly(QuadrotorSim(SimConfig(**sim_params)), PolicyPilot(ppo_run), 30,
               seed=episode_seed(0, 0))
    print('max |ONNX flight - SB3 flight| m:', np.max(np.abs(traj[:, 1:] - twin)))
    assert np.max(np.abs(traj[:, 1:] - twin)) <= 1e-6
