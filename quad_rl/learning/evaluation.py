"""Evaluation of a trained policy on held-out starts, in process (bit-identical to the graph):
the mean distance to target over the last 5 s, the mean rotor speed and the crashes, and the
figure of distance against time for each start."""

from __future__ import annotations

from pathlib import Path
from typing import Any, Callable

import numpy as np

from quad_rl.sim.hover_env import HoverEnv
from quad_rl.files import write_atomically
from quad_rl.learning.train_config import algorithm_class, TrainConfig

# Per-step series of an evaluated episode (left out of eval.json).
SERIES = ('distance_m', 'rotor_rpm')
# The tail of an episode the distance is averaged over, s.
LAST_S = 5.0


def in_process_env(cfg: TrainConfig) -> HoverEnv:
    """The run's hover env in this process: its task, simulator, reward and disturbance."""
    task, sim, reward = cfg.configs()
    return HoverEnv(task, sim, reward, disturbance=cfg.disturbance or None)


def deterministic_act(model, vecnorm=None) -> Callable[[np.ndarray], np.ndarray]:
    """``act(observation) -> action`` of an SB3 model, deterministic, the observation
    normalized first by ``vecnorm`` (a VecNormalize) when there is one."""
    def act(obs: np.ndarray) -> np.ndarray:
        o = vecnorm.normalize_obs(obs) if vecnorm is not None else obs
        return model.predict(o, deterministic=True)[0]
    return act


def evaluate(policy_path: Path, cfg: TrainConfig, seeds,
             vecnorm_path: Path | None = None) -> dict[str, Any]:
    """Fly the saved policy deterministically from each seed's start; report the mean
    distance to target over the last 5 s, the mean rotor speed and the crashes."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    algo = algorithm_class(cfg.algo)
    model = algo.load(str(policy_path), device='cpu')
    env = in_process_env(cfg)
    norm = None
    if vecnorm_path is not None and vecnorm_path.exists():
        norm = VecNormalize.load(str(vecnorm_path), DummyVecEnv([lambda: env]))
        norm.training, norm.norm_reward = False, False
    try:
        return fly_and_score(env, deterministic_act(model, norm), seeds)
    finally:
        env.close()


def fly_and_score(env: HoverEnv, act: Callable[[np.ndarray], np.ndarray],
                  seeds, on_reset: Callable[[], None] | None = None) -> dict[str, Any]:
    """Fly ``act(observation) -> action`` in ``env`` from each seed's start until the episode
    ends (``on_reset()`` after each reset, for a controller with state of its own); the
    metric of :func:`evaluate`."""
    episodes = []
    for seed in seeds:
        obs, info = env.reset(seed=int(seed))
        if on_reset is not None:
            on_reset()
        distances, rpm, crashed = [info['distance_m']], [], False
        for _ in range(env.task.max_steps):
            obs, _, terminated, truncated, info = env.step(act(obs))
            distances.append(info['distance_m'])
            rpm.append(info['mean_rotor_rpm'])
            if terminated:
                crashed = True
                break
            if truncated:
                break
        tail = int(round(LAST_S * env.sim.cfg.ctrl_freq_hz))
        episodes.append({'seed': int(seed), 'crashed': crashed,
                         'distance_last_5s_m': float(np.mean(distances[-tail:])),
                         'mean_rotor_rpm': float(np.mean(rpm)) if rpm else 0.0,
                         'distance_m': distances, 'rotor_rpm': rpm})
    ok = [e['distance_last_5s_m'] for e in episodes if not e['crashed']]
    return {'episodes': episodes, 'crashes': sum(e['crashed'] for e in episodes),
            'mean_distance_last_5s_m': float(np.mean([e['distance_last_5s_m']
                                                      for e in episodes])),
            'mean_distance_last_5s_m_uncrashed': float(np.mean(ok)) if ok else float('nan'),
            'mean_rotor_rpm': float(np.mean([e['mean_rotor_rpm'] for e in episodes]))}


def plot_evaluation(result: dict, path: Path, title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    fig, ax = plt.subplots(figsize=(7, 4), constrained_layout=True)
    for e in result['episodes']:
        t = np.arange(len(e['distance_m'])) / 30.0
        ax.plot(t, e['distance_m'], color='tab:red' if e['crashed'] else 'tab:blue', alpha=0.6,
                lw=1)
    ax.axhline(0.05, color='k', ls='--', lw=1, label='5 cm')
    ax.axvspan(3.0, 8.0, color='0.9', label='last 5 s')
    ax.set_xlabel('sim time [s]')
    ax.set_ylabel('distance to target [m]')
    ax.set_yscale('log')
    ax.set_title(f'{title}\nmean over last 5 s: {result["mean_distance_last_5s_m"]:.3f} m, '
                 f'crashes {result["crashes"]}/{len(result["episodes"])}')
    ax.legend(loc='upper right')
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
