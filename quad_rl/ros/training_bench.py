"""Training throughput per way of running the envs, as ratios to one in-process env measured in
the same run: env steps/s (random actions, episodes reset as they end) and PPO steps/s (SB3's
defaults and the shipped recipe), in interleaved rounds, medians (bench/bench_training.py)."""

from __future__ import annotations

import dataclasses
import json
import os
import tempfile
import time
from pathlib import Path

import numpy as np

from quad_rl.paths import config_dir
from quad_rl.processes import apply_ros_environment
from quad_rl.ros.bench import interleaved_medians
from quad_rl.ros.lockstep_env import graph_vec_env
from quad_rl.train_config import TrainConfig, load_train_config
from quad_rl.training import in_process_env, in_process_vec_env, train

# (label, graph or 'subprocess' for in-process envs in SubprocVecEnv worker processes, envs)
CASES = [('in process', 'in-process', 1), ('in process, SubprocVecEnv', 'subprocess', 2),
         ('composed', 'composed', 1), ('composed', 'composed', 4),
         ('processes', 'processes', 1), ('processes', 'processes', 2),
         ('processes', 'processes', 4)]
RECIPES = ('env', 'ppo defaults', 'ppo shipped')


def vec_env_factory(kind: str):
    """The VecEnv factory of a case: in process, SubprocVecEnv workers, or the graph's."""
    if kind == 'in-process':
        return in_process_vec_env
    if kind == 'subprocess':
        def subprocess_vec_env(cfg: TrainConfig, log_dir):
            from stable_baselines3.common.vec_env import SubprocVecEnv
            return SubprocVecEnv([lambda: in_process_env(cfg) for _ in range(cfg.n_envs)],
                                 start_method='fork')
        return subprocess_vec_env
    return graph_vec_env


def recipe_config(recipe: str, kind: str, n: int, steps: int) -> TrainConfig:
    """The shipped recipe (config/train_hover.yaml), or TrainConfig's defaults (SB3's PPO
    hyperparameters), for ``n`` envs of ``kind`` and ``steps`` steps."""
    graph = 'in-process' if kind == 'subprocess' else kind
    base = (load_train_config(config_dir() / 'train_hover.yaml') if recipe == 'ppo shipped'
            else TrainConfig())
    return dataclasses.replace(base, graph=graph, n_envs=n, total_timesteps=steps,
                               eval_seeds=[10000], checkpoint_every_steps=steps)


def env_rate(kind: str, n: int, steps: int) -> float:
    """Env steps/s of ``n`` envs of ``kind`` under uniformly random actions: episodes end
    (crash or time limit) and the VecEnv resets them, so resets are in the rate."""
    cfg = recipe_config('env', kind, n, steps)
    venv = vec_env_factory(kind)(cfg, None)
    try:
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, (steps // n, n, 4)).astype(np.float32)
        start = time.perf_counter()
        for a in actions:
            venv.step(a)
        return len(actions) * n / (time.perf_counter() - start)
    finally:
        venv.close()


def ppo_rate(recipe: str, kind: str, n: int, steps: int) -> float:
    """PPO training steps/s (rollouts and updates; the evaluation at the end not counted)."""
    with tempfile.TemporaryDirectory() as tmp:
        run = train(recipe_config(recipe, kind, n, steps), Path(tmp), progress=False,
                    vec_env_factory=vec_env_factory(kind))
        return json.loads((run / 'eval.json').read_text())['train_steps_per_s']


def run_training_benchmarks(env_steps: int = 3000, ppo_steps: int = 8192, rounds: int = 3,
                            recipes=RECIPES) -> dict:
    """Print (as a Markdown table, with the load average) and return the medians of every
    case and recipe; ratios are to the first case, one in-process env."""
    apply_ros_environment()
    cases = []
    for recipe in recipes:
        for label, kind, n in CASES:
            if recipe == 'env':
                def case(kind=kind, n=n):
                    return env_rate(kind, n, env_steps)
            else:
                def case(recipe=recipe, kind=kind, n=n):
                    return ppo_rate(recipe, kind, n, ppo_steps)
            cases.append(((recipe, label, n), case))
    load_before = os.getloadavg()
    medians = interleaved_medians(cases, rounds)
    load_after = os.getloadavg()
    print(f'load average {load_before[0]:.2f} before, {load_after[0]:.2f} after; '
          f'{rounds} interleaved rounds, medians; env {env_steps} steps, PPO {ppo_steps}')
    print('| case | envs | ' + ' | '.join(f'{r} steps/s | ratio' for r in recipes) + ' |')
    print('|---|---:|' + '---:|---:|' * len(recipes))
    for label, _, n in CASES:
        cells = []
        for recipe in recipes:
            rate = medians[(recipe, label, n)][0]
            reference = medians[(recipe, CASES[0][0], CASES[0][2])][0]
            cells += [f'{rate:.0f}', f'{rate / reference:.2f}']
        print(f'| {label} | {n} | ' + ' | '.join(cells) + ' |')
    return medians
