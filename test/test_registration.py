"""The hover task as a registered gymnasium env: ``import quad_rl`` registers it (cheaply, by
an entry-point string), ``gymnasium.make`` builds it in process or over the graph, and it
passes gymnasium's env checker."""

from __future__ import annotations

import subprocess
import sys
import warnings

import gymnasium
import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

import quad_rl  # noqa: F401  (registers quad_rl/Hover-v0)
from quad_rl.config import ConfigError
from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
from quad_rl.control.reward import RewardConfig

OVERRIDES = {'task': {'action_scale': 0.15, 'action_history_steps': 0},
             'reward': {'mode': 'mean_pid'}}


def rollout(env, seed: int, steps: int = 30) -> np.ndarray:
    obs, _ = env.reset(seed=seed)
    rng = np.random.default_rng(seed)
    out = [obs]
    for _ in range(steps):
        obs, reward, terminated, truncated, _ = env.step(rng.uniform(-1, 1, 4))
        out.append(np.append(obs, reward))
        if terminated or truncated:
            break
    return np.concatenate(out)


def checked(env) -> None:
    """gymnasium's env checker, with any warning it gives an error."""
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        check_env(env.unwrapped, skip_render_check=True)


def test_import_registers_the_env_without_importing_it():
    code = ('import sys, gymnasium, quad_rl; '
            "print('quad_rl/Hover-v0' in gymnasium.registry, sorted(m for m in sys.modules "
            "if m.startswith('quad_rl') or m in ('pybullet', 'torch', 'rclpy')))")
    out = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                         check=True, timeout=60).stdout.split(maxsplit=1)
    assert out == ['True', "['quad_rl']\n"]


def test_gymnasium_make_builds_the_hover_env_that_passes_check_env():
    env = gymnasium.make('quad_rl/Hover-v0', **OVERRIDES)
    twin = HoverEnv(HoverTaskConfig(**OVERRIDES['task']),
                    reward=RewardConfig(**OVERRIDES['reward']))
    try:
        checked(env)
        assert env.observation_space.shape == (12,)
        assert np.array_equal(rollout(env, 3), rollout(twin, 3))
    finally:
        env.close()
        twin.close()


@pytest.mark.parametrize('kwargs, named', [
    ({'graph': 'ros'}, "graph='ros'"),
    ({'task': {'action_scale': -1}}, 'action_scale=-1'),
    ({'reward': {'mode': 'best'}}, "mode='best'"),
    ({'namespace': '/quad_0'}, "namespace='/quad_0'"),
])
def test_bad_arguments_of_make_are_one_line_errors(kwargs, named):
    with pytest.raises(ConfigError) as err:
        gymnasium.make('quad_rl/Hover-v0', **kwargs)
    assert named in str(err.value) and '\n' not in str(err.value)


@pytest.mark.slow
@pytest.mark.parametrize('graph', ['composed', 'processes'])
def test_gymnasium_make_over_the_graph_passes_check_env(ros_env, ros_namespace, graph):
    env = gymnasium.make('quad_rl/Hover-v0', graph=graph, namespace=ros_namespace,
                         **OVERRIDES)
    twin = gymnasium.make('quad_rl/Hover-v0', **OVERRIDES)
    try:
        checked(env)
        assert type(env.unwrapped).__name__ == 'LockstepHoverEnv'
        assert np.array_equal(rollout(env, 5), rollout(twin, 5))
    finally:
        env.close()
        twin.close()
