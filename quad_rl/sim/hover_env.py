"""In-process hover env (no ROS): the gymnasium env on the core simulator, the speed reference
and parity twin of the env that runs over the ROS graph."""

from __future__ import annotations

import copy
import dataclasses
import math

import gymnasium as gym
import numpy as np

from quad_rl.config import (episode_seed, field, require, require_non_negative, require_positive,
                            require_vector)
from quad_rl.disturbances.params import parse_ros_parameters
from quad_rl.disturbances import DisturbanceInput, build_disturbance
from quad_rl.sim.physics import RPM_TO_RAD_S, QuadrotorSim, QuadState, SimConfig
from quad_rl.control.reward import ATTENTION_MODES, MultiPidReward, RewardConfig


@dataclasses.dataclass
class HoverTaskConfig:
    """The hover task of docs/design.md §8: fly to a target and hold it."""

    target_position_m: list = field([0.0, 0.0, 1.0], 'Target position, m.')
    episode_s: float = field(8.0, 'Episode length (time limit, truncation), s.')
    start_radius_m: float = field(0.5, 'Starts are drawn uniformly in a ball of this radius '
                                  'around the target, m.')
    action_scale: float = field(0.05, 'Normalized action a in [-1, 1] commands '
                                'hover_rpm * (1 + action_scale * a).')
    action_history_steps: int = field(15, 'Past actions in the observation (ctrl_freq / 2).')
    error_integral_clip_m_s: float = field(0.0, 'With > 0, the observation ends with the '
                                           'integral over the episode of the position error '
                                           '(m s, each axis held within +-this: anti-windup), '
                                           'what a PID integrates; 0 = not observed.')
    bound_xy_m: float = field(1.5, 'Episode terminates when |x| or |y| exceeds this, m.')
    bound_z_m: float = field(2.0, 'Episode terminates above this altitude, m.')
    min_z_m: float = field(0.02, 'Episode terminates below this altitude (ground hit), m.')
    max_tilt_rad: float = field(0.4, 'Episode terminates when roll or pitch exceeds this, rad.')
    termination_penalty: float = field(0.0, 'Subtracted from the reward of the step that leaves '
                                       'the flight envelope, the same for every reward mode '
                                       '(so no reward makes ending an episode early pay).')

    def validate(self) -> None:
        require_vector('target_position_m', self.target_position_m, 3)
        require_positive('episode_s', self.episode_s)
        require_non_negative('start_radius_m', self.start_radius_m)
        require_positive('action_scale', self.action_scale)
        require_non_negative('error_integral_clip_m_s', self.error_integral_clip_m_s)
        require(isinstance(self.action_history_steps, int) and self.action_history_steps >= 0,
                'action_history_steps', self.action_history_steps, 'an integer >= 0')
        for name in ('bound_xy_m', 'bound_z_m', 'max_tilt_rad'):
            require_positive(name, getattr(self, name))
        require_non_negative('min_z_m', self.min_z_m)
        require_non_negative('termination_penalty', self.termination_penalty)
        require(self.termination_penalty <= 1e6, 'termination_penalty',
                self.termination_penalty, 'a value in [0, 1e6]')


# The observation, in order: (name, size, meaning); the sizes of the last two depend on the
# task (HoverTask.observation_layout).
OBSERVATION_LAYOUT = (
    ('position_error_m', 3, 'position minus target, world frame (ENU)'),
    ('rpy_rad', 3, 'roll, pitch, yaw'),
    ('velocity_mps', 3, 'linear velocity, world frame'),
    ('angular_velocity_rad_s', 3, 'body rates, body frame (FLU)'),
    ('action_history', None, 'the last action_history_steps actions, newest first, 4 each'),
    ('position_error_integral_m_s', None, 'the integral of position_error_m since the start, '
     'each axis clipped to +-error_integral_clip_m_s (absent when that is 0)'),
)


class HoverTask:
    """What the in-process env and the graph env share: starts, actions, observations and
    episode ends, as pure functions of the state."""

    def __init__(self, task: HoverTaskConfig, sim: SimConfig):
        task.validate()
        self.cfg, self.sim_cfg = task, sim
        self.target = np.asarray(task.target_position_m, float)
        self.max_steps = int(round(task.episode_s * sim.ctrl_freq_hz))
        self.history = np.zeros((task.action_history_steps, 4))
        self.integral = np.zeros(3 if task.error_integral_clip_m_s else 0)
        # Position error, roll/pitch/yaw, velocity, body rates, then the action history and the
        # error integral; the observation is clipped to these limits, which the flight envelope
        # stays well inside.
        high = np.concatenate([np.full(3, 4.0), np.full(3, math.pi), np.full(3, 10.0),
                               np.full(3, 50.0), np.ones(4 * task.action_history_steps),
                               np.full(len(self.integral), task.error_integral_clip_m_s)])
        self.observation_space = gym.spaces.Box(-high.astype(np.float32),
                                                high.astype(np.float32), dtype=np.float32)
        self.action_space = gym.spaces.Box(-1.0, 1.0, (4,), np.float32)

    def start_position(self, rng: np.random.Generator) -> np.ndarray:
        direction = rng.normal(size=3)
        direction /= np.linalg.norm(direction)
        radius = self.cfg.start_radius_m * rng.uniform() ** (1.0 / 3.0)
        return self.target + radius * direction

    def rotor_speeds_rad_s(self, action) -> np.ndarray:
        a = np.clip(np.asarray(action, float), -1.0, 1.0)
        return self.sim_cfg.hover_rpm * RPM_TO_RAD_S * (1.0 + self.cfg.action_scale * a)

    def observation_layout(self) -> list[tuple[str, int, str]]:
        """OBSERVATION_LAYOUT with this task's sizes."""
        sizes = {'action_history': self.history.size,
                 'position_error_integral_m_s': len(self.integral)}
        return [(name, sizes.get(name, size), meaning)
                for name, size, meaning in OBSERVATION_LAYOUT]

    def reset(self) -> None:
        self.history[:] = 0.0
        self.integral[:] = 0.0

    def observe(self, state: QuadState, action=None) -> np.ndarray:
        """The observation of ``state``; ``action`` (None at the episode's start) is the one
        that led to it: it enters the history, and the error integral advances one period."""
        error = state.position_m - self.target
        if action is not None and len(self.history):
            self.history = np.roll(self.history, 1, axis=0)
            self.history[0] = np.clip(action, -1.0, 1.0)
        if action is not None and len(self.integral):
            clip = self.cfg.error_integral_clip_m_s
            self.integral = np.clip(self.integral + error * self.sim_cfg.ctrl_dt_s, -clip, clip)
        obs = np.concatenate([error, state.rpy_rad(), state.velocity_mps,
                              state.angular_velocity_rad_s, self.history.ravel(),
                              self.integral]).astype(np.float32)
        return np.clip(obs, self.observation_space.low, self.observation_space.high)

    def terminated(self, state: QuadState) -> bool:
        x, y, z = state.position_m
        roll, pitch, _ = state.rpy_rad()
        c = self.cfg
        return bool(abs(x) > c.bound_xy_m or abs(y) > c.bound_xy_m or z > c.bound_z_m
                    or z < c.min_z_m or max(abs(roll), abs(pitch)) > c.max_tilt_rad)

    def reward(self, reward: float, terminated: bool) -> float:
        """The training reward of a step: the reward node's, less the termination penalty
        on the step that left the envelope."""
        return float(reward) - self.cfg.termination_penalty if terminated else float(reward)

    def info(self, state: QuadState) -> dict:
        return {'distance_m': float(np.linalg.norm(state.position_m - self.target)),
                'mean_rotor_rpm': float(np.mean(state.rotor_rpm))}


class ReplayableEpisodes:
    """What the in-process env and the graph env share to be resumed mid-episode: the record
    of the episode in flight (the generator state its start was drawn from, its number, the
    actions since) and its replay, which brings a fresh env to the same state to the bit
    (physics, disturbances and rewards are deterministic functions of these)."""

    np_random: np.random.Generator
    task: HoverTask
    _episode: int
    _record: dict | None = None

    def _begin_episode(self) -> tuple[np.ndarray, int]:
        """The next episode's start and simulator seed, drawn in this order by every env (one
        seed gives one start in all), and its record begun."""
        self._record = {'rng': copy.deepcopy(self.np_random.bit_generator.state),
                        'episode': self._episode, 'actions': []}
        self._episode += 1
        return self.task.start_position(self.np_random), int(self.np_random.integers(2**31))

    def _record_action(self, action) -> None:
        self._record['actions'].append(np.array(action, copy=True))

    def episode_record(self) -> dict:
        """The record of the episode in flight, for :meth:`replay_episode`."""
        return copy.deepcopy(self._record)

    def replay_episode(self, record: dict) -> np.ndarray:
        """Start the recorded episode again and step its actions; returns the observation
        they lead to (the one the recorded env had)."""
        rng = np.random.Generator(np.random.PCG64())
        rng.bit_generator.state = record['rng']
        self.np_random = rng
        self._episode = record['episode']
        obs, _ = self.reset()
        for action in record['actions']:
            obs = self.step(action)[0]
        return obs


class HoverEnv(ReplayableEpisodes, gym.Env):
    """Gymnasium hover env on the in-process simulator. ``reset(seed)`` draws the start from
    the seed; the time limit gives ``truncated``, leaving the flight envelope ``terminated``.
    ``disturbance`` takes the disturbance node's parameters (config/disturbance.yaml form):
    each step's force and wind come from the state before the step, as over the graph."""

    metadata = {'render_modes': []}

    def __init__(self, task: HoverTaskConfig | None = None, sim: SimConfig | None = None,
                 reward: RewardConfig | None = None, disturbance: dict | None = None):
        super().__init__()
        self.sim = QuadrotorSim(sim or SimConfig())
        self.disturbance = (build_disturbance(parse_ros_parameters(disturbance)[1],
                                              self.sim.cfg.ctrl_dt_s) if disturbance else None)
        self._episode = -1
        self.task = HoverTask(task or HoverTaskConfig(), self.sim.cfg)
        reward = reward or RewardConfig(mode='env')
        self.reward = MultiPidReward(dataclasses.replace(
            reward, target_position_m=list(self.task.cfg.target_position_m),
            dt_s=self.sim.cfg.ctrl_dt_s))
        self.observation_space = self.task.observation_space
        self.action_space = self.task.action_space
        self._steps = 0

    def reset(self, *, seed: int | None = None, options: dict | None = None):
        super().reset(seed=seed)
        start, sim_seed = self._begin_episode()
        state = self.sim.reset(seed=sim_seed, position_m=start)
        if self.disturbance is not None:
            self.disturbance.reset(episode_seed(sim_seed, self._episode))
        self.task.reset()
        self.reward.reset()
        self.reward.step(state.position_m)
        self._steps = 0
        return self.task.observe(state), self.task.info(state)

    def _begin_episode(self) -> tuple[np.ndarray, int]:
        drawn = super()._begin_episode()
        if self.reward.learner is not None:
            # The learned reward trains at every step: it is replayed from its state here.
            self._record['reward'] = self.reward.state_dict()
        return drawn

    def replay_episode(self, record: dict) -> np.ndarray:
        if 'reward' in record:
            self.reward.load_state_dict(record['reward'])
        return super().replay_episode(record)

    def step(self, action):
        self._record_action(action)
        if self.disturbance is not None:
            now = self.sim.state
            force, wind = self.disturbance.step(self._steps * self.sim.cfg.ctrl_dt_s,
                                                DisturbanceInput(now.position_m,
                                                                 now.velocity_mps))
            self.sim.set_disturbance(force_n=force, torque_nm=np.zeros(3), wind_mps=wind)
        state = self.sim.step(self.task.rotor_speeds_rad_s(action))
        self._steps += 1
        out = self.reward.step(state.position_m)
        terminated = self.task.terminated(state)
        truncated = not terminated and self._steps >= self.task.max_steps
        info = self.task.info(state)
        info['env_reward'] = out.env_reward
        if self.reward.mode in ATTENTION_MODES:
            info['reward_weights'], info['reward_q'] = out.weights, out.q_values
        return (self.task.observe(state, action), self.task.reward(out.reward, terminated),
                terminated, truncated, info)

    def close(self):
        self.sim.close()
