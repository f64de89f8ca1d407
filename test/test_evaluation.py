"""The evaluation metric (quad_rl.learning.evaluation) on scripted pilots, against the env's
own infos."""

from __future__ import annotations

import numpy as np
import pytest

from quad_rl.learning.evaluation import fly_and_score
from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig

TAIL_STEPS = 150  # the last 5 s at 30 Hz


def climb_and_hold(obs: np.ndarray) -> np.ndarray:
    """PD on altitude only: z settles 0.3 m above the target, x and y stay where they start."""
    return np.full(4, -1.5 * (obs[2] - 0.3) - 1.0 * obs[8])


def flight(env: HoverEnv, act, seed: int) -> tuple[list, list, bool]:
    """(distances from the reset's and each step's info, rotor rpm of each step, terminated)."""
    obs, info = env.reset(seed=seed)
    distances, rpm = [info['distance_m']], []
    while True:
        obs, _, terminated, truncated, info = env.step(act(obs))
        distances.append(info['distance_m'])
        rpm.append(info['mean_rotor_rpm'])
        if terminated or truncated:
            return distances, rpm, terminated


def test_distance_is_averaged_over_the_last_five_seconds():
    env, twin = HoverEnv(), HoverEnv()
    seeds = [3, 4]
    result = fly_and_score(env, climb_and_hold, seeds)
    assert result['crashes'] == 0 and [e['seed'] for e in result['episodes']] == seeds
    tails = []
    for episode, seed in zip(result['episodes'], seeds):
        distances, rpm, terminated = flight(twin, climb_and_hold, seed)
        assert not terminated and len(distances) == 241  # 8 s at 30 Hz and the start
        tails.append(np.mean(distances[-TAIL_STEPS:]))
        # The vehicle climbs, so the whole episode's mean is another number.
        assert abs(np.mean(distances) - tails[-1]) > 1e-2
        assert not episode['crashed']
        assert episode['distance_last_5s_m'] == pytest.approx(tails[-1], rel=1e-12)
        assert episode['mean_rotor_rpm'] == pytest.approx(np.mean(rpm), rel=1e-12)
        assert episode['distance_m'] == distances and episode['rotor_rpm'] == rpm
    assert result['mean_distance_last_5s_m'] == pytest.approx(np.mean(tails), rel=1e-12)
    uncrashed = result['mean_distance_last_5s_m_uncrashed']
    assert uncrashed == pytest.approx(np.mean(tails), rel=1e-12)


def test_a_pilot_that_cuts_the_rotors_crashes_and_is_left_out_of_the_uncrashed_mean():
    # With action_scale 1, action -1 stops the rotors: starts left of the target fall to the
    # floor, the others hover in place.
    task = HoverTaskConfig(action_scale=1.0)
    env, twin = HoverEnv(task), HoverEnv(task)

    def drop_if_left(obs):
        return np.full(4, -1.0 if obs[0] < 0 else 0.0)

    seeds = [0, 4, 5]
    result = fly_and_score(env, drop_if_left, seeds)
    crashed, kept = [], []
    for episode, seed in zip(result['episodes'], seeds):
        distances, _, terminated = flight(twin, drop_if_left, seed)
        assert episode['crashed'] == terminated
        assert episode['distance_m'] == distances
        if terminated:
            assert len(distances) < TAIL_STEPS  # a crash ends the episode within 5 s
            crashed.append(seed)
            assert episode['distance_last_5s_m'] == pytest.approx(np.mean(distances),
                                                                  rel=1e-12)
        else:
            kept.append(np.mean(distances[-TAIL_STEPS:]))
    assert 0 < len(crashed) < len(seeds)
    assert result['crashes'] == len(crashed)
    uncrashed = result['mean_distance_last_5s_m_uncrashed']
    assert uncrashed == pytest.approx(np.mean(kept), rel=1e-12)
    every_rotor_stopped = fly_and_score(env, lambda obs: np.full(4, -1.0), [0, 1])
    assert every_rotor_stopped['crashes'] == 2
    assert np.isnan(every_rotor_stopped['mean_distance_last_5s_m_uncrashed'])
