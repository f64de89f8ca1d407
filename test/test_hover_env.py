"""The in-process hover env honours the gymnasium contract."""

import dataclasses
import warnings

import numpy as np
import pytest
from gymnasium.utils.env_checker import check_env

from quad_rl.config import ConfigError
from quad_rl.sim.hover_env import HoverEnv, HoverTask, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.control.reward import RewardConfig


def test_passes_the_gymnasium_env_checker_without_warnings():
    env = HoverEnv()
    with warnings.catch_warnings():
        warnings.simplefilter('error')
        check_env(env, skip_render_check=True)


def test_starts_within_the_start_radius_and_is_seeded():
    env = HoverEnv()
    a = [env.reset(seed=s)[1]['distance_m'] for s in range(20)]
    b = [env.reset(seed=s)[1]['distance_m'] for s in range(20)]
    assert a == b and max(a) <= 0.5 and len(set(a)) == 20


def test_time_limit_truncates_and_leaving_the_envelope_terminates():
    env = HoverEnv(HoverTaskConfig(start_radius_m=0.0, episode_s=1.0))
    env.reset(seed=0)
    for step in range(30):
        # Zero action is hover rpm: stays inside the envelope until the time limit.
        _, _, terminated, truncated, _ = env.step(np.zeros(4))
        assert not terminated
        assert truncated == (step == 29)
    env.reset(seed=0)
    for _ in range(300):
        _, _, terminated, truncated, info = env.step(np.ones(4))  # full climb
        if terminated:
            break
    assert terminated and not truncated


def test_observation_carries_the_action_history():
    env = HoverEnv(HoverTaskConfig(action_history_steps=3))
    env.reset(seed=0)
    obs, *_ = env.step(np.array([0.5, -0.5, 0.25, 0.0]))
    assert np.allclose(obs[12:16], [0.5, -0.5, 0.25, 0.0]) and np.allclose(obs[16:], 0.0)


def test_observation_ends_with_the_clipped_integral_of_the_position_error():
    # The integral advances by error * dt with each step's observation, each axis held within
    # the clip; a reset clears it; it is not observed unless asked for.
    assert HoverEnv().observation_space.shape == (12 + 4 * 15,)
    task = HoverTaskConfig(action_history_steps=0, error_integral_clip_m_s=0.02)
    env = HoverEnv(task, SimConfig(ground_effect=False))
    obs, _ = env.reset(seed=3)
    assert obs.shape == (15,) and np.all(obs[12:] == 0.0)
    dt, integral, clipped = env.sim.cfg.ctrl_dt_s, np.zeros(3), np.zeros(3, bool)
    for _ in range(6):
        obs, *_ = env.step(np.zeros(4))
        integral = np.clip(integral + obs[:3].astype(float) * dt, -0.02, 0.02)
        clipped |= np.abs(integral) == 0.02
        np.testing.assert_allclose(obs[12:], integral, rtol=0, atol=1e-7)
    assert clipped.any() and not clipped.all()  # one axis reached the clip, one did not
    obs, _ = env.reset(seed=3)
    assert np.all(obs[12:] == 0.0)


def test_the_error_integral_does_not_wind_up_past_its_clip():
    # Held at the clip for a long time, it leaves it with the first step of opposite error.
    task = HoverTask(HoverTaskConfig(error_integral_clip_m_s=0.1), SimConfig())
    state = HoverEnv().sim.state
    dt = SimConfig().ctrl_dt_s
    for _ in range(100):
        task.observe(dataclasses.replace(state, position_m=task.target + 0.5), np.zeros(4))
    obs = task.observe(dataclasses.replace(state, position_m=task.target - 0.5), np.zeros(4))
    np.testing.assert_allclose(obs[-3:], 0.1 - 0.5 * dt, rtol=1e-6)


def test_a_negative_error_integral_clip_is_one_line_naming_it():
    with pytest.raises(ConfigError) as err:
        HoverEnv(HoverTaskConfig(error_integral_clip_m_s=-1.0))
    assert str(err.value).startswith('error_integral_clip_m_s=') and '\n' not in str(err.value)


@pytest.mark.parametrize('mode', ['env', 'mean_pid', 'frozen'])
def test_termination_penalty_lands_on_the_step_that_leaves_the_envelope_only(mode):
    """The same flight with and without the penalty: every reward is the same except the
    terminating step's, which is lower by exactly the penalty, whatever the reward mode."""
    def fly(penalty: float):
        env = HoverEnv(HoverTaskConfig(termination_penalty=penalty),
                       reward=RewardConfig(mode=mode))
        env.reset(seed=3)
        rewards, terminated = [], False
        while not terminated:  # one rotor at full thrust: it flips within a second
            _, reward, terminated, truncated, _ = env.step(np.array([1.0, -1.0, -1.0, -1.0]))
            assert not truncated
            rewards.append(reward)
        return np.array(rewards)

    plain, penalized = fly(0.0), fly(7.5)
    assert len(plain) == len(penalized) > 1
    assert np.array_equal(plain[:-1], penalized[:-1])
    assert penalized[-1] == plain[-1] - 7.5
