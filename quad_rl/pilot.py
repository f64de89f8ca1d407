"""A trained policy behind the controller interface, so the controller node and the in-process
flight fly it exactly as they fly the PID."""

from __future__ import annotations

import pickle
from pathlib import Path

import numpy as np

from quad_rl.config import ConfigError
from quad_rl.hover_env import HoverTask
from quad_rl.train_config import algorithm_class, load_train_config


class PolicyPilot:
    """A trained policy behind the controller interface (``reset()``, ``compute(state)`` ->
    rotor speeds in rad/s), so the controller node and the in-process flight can fly it."""

    def __init__(self, run_dir: str | Path):
        run_dir = Path(run_dir)
        policy = run_dir / 'final.zip'
        if not policy.exists():
            raise ConfigError(f'policy_run={str(run_dir)!r} is invalid: expected a run folder '
                              'of quad-rl train holding final.zip')
        self.cfg = load_train_config(run_dir / 'config.yaml')
        task_cfg, sim_cfg, _ = self.cfg.configs()
        self.task = HoverTask(task_cfg, sim_cfg)
        self.model = algorithm_class(self.cfg.algo).load(str(policy), device='cpu')
        norm_path = run_dir / 'final_vecnormalize.pkl'
        self._norm = None
        if norm_path.exists():
            # What VecNormalize.save wrote, without the env it needs only for training.
            with open(norm_path, 'rb') as f:
                self._norm = pickle.load(f)
        self._last_action = None

    def reset(self) -> None:
        self.task.reset()
        self._last_action = None

    def compute(self, state) -> np.ndarray:
        obs = self.task.observe(state, self._last_action)
        if self._norm is not None:
            obs = self._norm.normalize_obs(obs)
        action, _ = self.model.predict(obs, deterministic=True)
        self._last_action = action
        return self.task.rotor_speeds_rad_s(action)
