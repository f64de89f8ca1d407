"""A trained policy behind the controller interface, so the controller node and the in-process
flight fly it exactly as they fly the PID: from a run folder with SB3, or from the ONNX file
of ``quad-rl export`` with onnxruntime alone (no torch, no SB3)."""

from __future__ import annotations

import json
import pickle
from pathlib import Path

import numpy as np

from quad_rl.config import ConfigError, from_mapping
from quad_rl.sim.hover_env import HoverTask, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.learning.train_config import algorithm_class, load_train_config


class TaskPilot:
    """A policy of the hover task behind the controller interface (``reset()``,
    ``compute(state)`` -> rotor speeds in rad/s): the task's observation of each state (with
    the actions so far) goes to ``act``, and its action becomes rotor speeds."""

    def __init__(self, task: HoverTask):
        self.task = task
        self._last_action = None

    def act(self, obs: np.ndarray) -> np.ndarray:
        raise NotImplementedError

    def reset(self) -> None:
        self.task.reset()
        self._last_action = None

    def compute(self, state) -> np.ndarray:
        action = self.act(self.task.observe(state, self._last_action))
        self._last_action = action
        return self.task.rotor_speeds_rad_s(action)


class PolicyPilot(TaskPilot):
    """The final policy of a ``quad-rl train`` run folder, deterministic, through SB3."""

    def __init__(self, run_dir: str | Path):
        run_dir = Path(run_dir)
        policy = run_dir / 'final.zip'
        if not policy.exists():
            raise ConfigError(f'policy_run={str(run_dir)!r} is invalid: expected a run folder '
                              'of quad-rl train holding final.zip')
        self.cfg = load_train_config(run_dir / 'config.yaml')
        task_cfg, sim_cfg, _ = self.cfg.configs()
        super().__init__(HoverTask(task_cfg, sim_cfg))
        self.model = algorithm_class(self.cfg.algo).load(str(policy), device='cpu')
        norm_path = run_dir / 'final_vecnormalize.pkl'
        self._norm = None
        if norm_path.exists():
            # What VecNormalize.save wrote, without the env it needs only for training.
            with open(norm_path, 'rb') as f:
                self._norm = pickle.load(f)

    def act(self, obs: np.ndarray) -> np.ndarray:
        """The deterministic action of one observation, or of a batch of them."""
        if self._norm is not None:
            obs = self._norm.normalize_obs(obs)
        return self.model.predict(obs, deterministic=True)[0]


def read_sidecar(onnx_path: str | Path) -> dict:
    """The JSON beside a policy.onnx (``quad-rl export``): how to feed it and use its output."""
    path = Path(onnx_path)
    sidecar = path.with_suffix('.json')
    if not path.is_file() or not sidecar.is_file():
        raise ConfigError(f'policy_onnx={str(path)!r} is invalid: expected a policy.onnx '
                          'written by quad-rl export, with its policy.json beside it')
    return json.loads(sidecar.read_text())


class OnnxPilot(TaskPilot):
    """A policy exported by ``quad-rl export`` (observation in, normalized action out, the
    observation normalization folded in), run by onnxruntime; the task comes from its JSON
    sidecar."""

    def __init__(self, onnx_path: str | Path):
        import onnxruntime
        self.meta = read_sidecar(onnx_path)
        super().__init__(HoverTask(from_mapping(HoverTaskConfig, self.meta['task'], 'task'),
                                   from_mapping(SimConfig, self.meta['sim'], 'sim')))
        options = onnxruntime.SessionOptions()
        options.intra_op_num_threads = options.inter_op_num_threads = 1
        self.session = onnxruntime.InferenceSession(str(onnx_path), options,
                                                    providers=['CPUExecutionProvider'])
        self._input = self.meta['input']

    def act(self, obs: np.ndarray) -> np.ndarray:
        return self.session.run(None, {self._input: obs[None].astype(np.float32)})[0][0]
