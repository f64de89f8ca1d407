"""Deployment without SB3: a run's final policy as ONNX (``quad-rl export``), the observation
clip and normalization folded in, so onnxruntime alone flies it (quad_rl.control.pilot.OnnxPilot),
and a JSON sidecar with what a user of the file needs: the observation layout, the action's
meaning (rotor speeds from hover rpm and the action scale), the control rate, the task."""

from __future__ import annotations

import dataclasses
import itertools
import json
import pickle
import warnings
from pathlib import Path

import numpy as np

from quad_rl.config import ConfigError
from quad_rl.files import write_atomically
from quad_rl.sim.hover_env import HoverTask
from quad_rl.sim.physics import RPM_TO_RAD_S
from quad_rl.learning.train_config import algorithm_class, load_train_config

FORMATS = ('onnx',)
INPUT, OUTPUT = 'observation', 'action'
OPSET = 17


def _deployed_module(policy, low: np.ndarray, high: np.ndarray, norm):
    """observation -> deterministic action, as SB3's predict computes it: clipped to the
    observation space, normalized as VecNormalize does (in float64, then float32), the
    policy's mean action, clipped to [-1, 1] (PPO, A2C) or squashed by tanh (SAC)."""
    import torch

    class Deployed(torch.nn.Module):
        def __init__(self):
            super().__init__()
            self.policy = policy
            self.register_buffer('low', torch.as_tensor(low, dtype=torch.float32))
            self.register_buffer('high', torch.as_tensor(high, dtype=torch.float32))
            if norm is not None:
                self.register_buffer('mean', torch.as_tensor(norm.obs_rms.mean,
                                                             dtype=torch.float64))
                self.register_buffer('std', torch.as_tensor(
                    np.sqrt(norm.obs_rms.var + norm.epsilon), dtype=torch.float64))
                self.clip_obs = float(norm.clip_obs)

        def forward(self, obs):
            x = torch.maximum(torch.minimum(obs, self.high), self.low)
            if norm is not None:
                x = torch.clamp((x.double() - self.mean) / self.std, -self.clip_obs,
                                self.clip_obs).float()
            if hasattr(self.policy, 'actor'):  # SAC: a squashed Gaussian
                actor = self.policy.actor
                return torch.tanh(actor.mu(actor.latent_pi(actor.features_extractor(x))))
            p = self.policy
            latent = p.mlp_extractor.forward_actor(p.pi_features_extractor(x))
            return torch.clamp(p.action_net(latent), -1.0, 1.0)

    return Deployed().eval()


def sidecar(cfg, run_dir: Path, timesteps: int, norm, onnx_name: str) -> dict:
    """What policy.json says about policy.onnx."""
    task_cfg, sim_cfg, _ = cfg.configs()
    task = HoverTask(task_cfg, sim_cfg)
    layout, start = [], 0
    for name, size, meaning in task.observation_layout():
        layout.append({'name': name, 'slice': [start, start + size], 'meaning': meaning})
        start += size
    return {
        'onnx': onnx_name, 'input': INPUT, 'output': OUTPUT, 'opset': OPSET,
        'run': str(run_dir), 'algo': cfg.algo, 'timesteps': timesteps,
        'observation': {
            'size': start, 'dtype': 'float32', 'layout': layout,
            'low': task.observation_space.low.tolist(),
            'high': task.observation_space.high.tolist(),
            'normalization': None if norm is None else {
                'folded_in': True, 'mean': norm.obs_rms.mean.tolist(),
                'var': norm.obs_rms.var.tolist(), 'epsilon': norm.epsilon,
                'clip': norm.clip_obs}},
        'action': {
            'size': 4, 'range': [-1.0, 1.0], 'rotors': 'rotor_0..3 (front-right, back-right, '
            'back-left, front-left)',
            'rotor_speed_rad_s': 'hover_rad_s * (1 + action_scale * clip(action, -1, 1))',
            'action_scale': task_cfg.action_scale, 'hover_rpm': sim_cfg.hover_rpm,
            'hover_rad_s': sim_cfg.hover_rpm * RPM_TO_RAD_S},
        'control_rate_hz': sim_cfg.ctrl_freq_hz,
        'task': dataclasses.asdict(task_cfg), 'sim': dataclasses.asdict(sim_cfg)}


def export_onnx(run_dir: Path, out: Path | None = None) -> tuple[Path, Path]:
    """Write ``out`` (default RUN/policy.onnx) and its JSON sidecar from RUN/final.zip and its
    normalization; returns both paths."""
    import torch
    run_dir = Path(run_dir)
    if not (run_dir / 'final.zip').is_file() or not (run_dir / 'config.yaml').is_file():
        raise ConfigError(f'run={str(run_dir)!r} is invalid: expected a run folder of quad-rl '
                          'train holding final.zip and config.yaml')
    out = Path(out) if out is not None else run_dir / 'policy.onnx'
    if out.suffix != '.onnx':
        raise ConfigError(f'--out {out} is invalid: expected a file name ending in .onnx')
    cfg = load_train_config(run_dir / 'config.yaml')
    model = algorithm_class(cfg.algo).load(str(run_dir / 'final.zip'), device='cpu')
    norm = None
    if (run_dir / 'final_vecnormalize.pkl').is_file():
        with open(run_dir / 'final_vecnormalize.pkl', 'rb') as f:
            norm = pickle.load(f)
    space = model.observation_space
    module = _deployed_module(model.policy, space.low, space.high, norm)
    example = torch.zeros((1,) + space.shape, dtype=torch.float32)

    def write(tmp):
        # The TorchScript exporter (deprecated since torch 2.9, and it says so): the
        # torch.export one needs onnxscript and gives the same few operators for this MLP.
        with warnings.catch_warnings():
            warnings.simplefilter('ignore', DeprecationWarning)
            torch.onnx.export(module, (example,), str(tmp), input_names=[INPUT],
                              output_names=[OUTPUT], opset_version=OPSET, dynamo=False,
                              dynamic_axes={INPUT: {0: 'batch'}, OUTPUT: {0: 'batch'}})
    write_atomically(out, write)
    meta = sidecar(cfg, run_dir, int(model.num_timesteps), norm, out.name)
    json_path = out.with_suffix('.json')
    write_atomically(json_path, lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=2)))
    return out, json_path


def recorded_observations(run_dir: Path, count: int = 1000) -> np.ndarray:
    """``count`` observations of the run's SB3 policy flying in process from the starts of
    seeds from its first held-out one on (as many episodes as it takes), (count, size)."""
    from quad_rl.learning.evaluation import in_process_env
    from quad_rl.control.pilot import PolicyPilot
    pilot = PolicyPilot(run_dir)
    env = in_process_env(pilot.cfg)
    seeds = itertools.count(pilot.cfg.eval_seeds[0])
    seen: list[np.ndarray] = []
    try:
        while len(seen) < count:
            obs, _ = env.reset(seed=int(next(seeds)))
            done = False
            while not done and len(seen) < count:
                seen.append(obs)
                obs, _, terminated, truncated, _ = env.step(pilot.act(obs))
                done = terminated or truncated
    finally:
        env.close()
    return np.array(seen)


def onnx_deviation(run_dir: Path, onnx_path: Path, observations: np.ndarray) -> float:
    """The largest |ONNX action - SB3 deterministic action| over ``observations``."""
    import onnxruntime
    from quad_rl.control.pilot import PolicyPilot
    ours = PolicyPilot(run_dir).act(observations)
    theirs = onnxruntime.InferenceSession(str(onnx_path)).run(
        None, {INPUT: observations.astype(np.float32)})[0]
    return float(np.max(np.abs(ours - theirs)))
