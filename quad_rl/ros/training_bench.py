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

from quad_rl.config import FIRST_EVAL_SEED
from quad_rl.paths import config_dir
from quad_rl.processes import apply_ros_environment
from quad_rl.ros.bench import interleaved_medians
from quad_rl.ros.lockstep_env import graph_vec_env
from quad_rl.learning.train_config import TrainConfig, load_train_config
from quad_rl.learning.training import in_process_env, in_process_vec_env, train

# (label, graph or 'subprocess' for in-process envs in SubprocVecEnv worker processes, envs,
# vehicles per fleet: 0 for one node set per env)
CASES = [('in process', 'in-process', 1, 0), ('in process, SubprocVecEnv', 'subprocess', 2, 0),
         ('composed', 'composed', 1, 0), ('composed', 'composed', 4, 0),
         ('processes', 'processes', 1, 0), ('processes', 'processes', 2, 0),
         ('processes', 'processes', 4, 0)]
# The fleet layouts against in-process envs of the same vehicle counts.
FLEET_CASES = ([('in process', 'in-process', n, 0) for n in (4, 8, 16, 32)]
               + [('in process, SubprocVecEnv', 'subprocess', n, 0) for n in (4, 8, 16)]
               + [(mode, mode, f * k, k) for mode in ('composed', 'processes')
                  for f in (1, 2) for k in (1, 4, 8, 16)])
RECIPES = ('env', 'ppo defaults', 'ppo shipped')
LABELS = {'in-process': 'in process', 'subprocess': 'in process, SubprocVecEnv',
          'composed': 'composed', 'processes': 'processes'}


def parse_case(text: str) -> tuple[str, str, int, int]:
    """A case of the table from ``KIND:N[:K]`` (K vehicles per fleet, 0 or none for one node
    set per env); a one-line ValueError names a bad one."""
    parts = text.split(':')
    try:
        kind, n, k = parts[0], int(parts[1]), int(parts[2]) if len(parts) > 2 else 0
    except (IndexError, ValueError):
        raise ValueError(f'case {text!r} is invalid: expected KIND:N[:K], e.g. processes:4:4')
    if kind not in LABELS or len(parts) > 3 or n < 1 or k < 0 or (k and (
            n % k or kind not in ('composed', 'processes'))):
        raise ValueError(f'case {text!r} is invalid: expected KIND in {", ".join(LABELS)}, '
                         'N >= 1 envs and K a divisor of N (fleets: composed or processes)')
    return LABELS[kind], kind, n, k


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


def tree_cpu_s(root: int | None = None) -> float:
    """CPU seconds (user and system) used so far by process ``root`` (default this one) and
    every live descendant of it, from /proc."""
    return sum(tree_cpu_by_process(root).values())


def tree_cpu_by_process(root: int | None = None) -> dict[str, float]:
    """:func:`tree_cpu_s` per kind of process: ``learner`` (``root``), and each descendant
    by the name of its executable (``fleet_simulator``, ``reward``, ...), summed over the
    processes of that name."""
    root = os.getpid() if root is None else root
    tick = os.sysconf('SC_CLK_TCK')
    parent, cpu = {}, {}
    for entry in os.listdir('/proc'):
        if not entry.isdigit():
            continue
        try:
            fields = Path(f'/proc/{entry}/stat').read_text().rsplit(')', 1)[1].split()
        except OSError:  # it just exited
            continue
        parent[int(entry)], cpu[int(entry)] = int(fields[1]), (int(fields[11])
                                                               + int(fields[12])) / tick
    out: dict[str, float] = {}
    for pid, seconds in cpu.items():
        p = pid
        while p not in (root, 0, 1) and p in parent:
            p = parent[p]
        if p == root:
            name = 'learner' if pid == root else _executable(pid)
            out[name] = out.get(name, 0.0) + seconds
    return out


def _executable(pid: int) -> str:
    """The name a node process runs as: the basename of its script (python3 SCRIPT ...) or
    of its program."""
    try:
        args = Path(f'/proc/{pid}/cmdline').read_bytes().split(b'\0')
    except OSError:
        return 'other'
    words = [Path(a.decode(errors='replace')).name for a in args if a]
    scripts = [w for w in words[1:2] if not w.startswith('-')] if words and \
        words[0].startswith('python') else []
    return (scripts or words or ['other'])[0]


def recipe_config(recipe: str, kind: str, n: int, steps: int, fleet: int = 0) -> TrainConfig:
    """The shipped recipe (config/train_hover.yaml), or TrainConfig's defaults (SB3's PPO
    hyperparameters), for ``n`` envs of ``kind`` and ``steps`` steps."""
    graph = 'in-process' if kind == 'subprocess' else kind
    base = (load_train_config(config_dir() / 'train_hover.yaml') if recipe == 'ppo shipped'
            else TrainConfig())
    return dataclasses.replace(base, graph=graph, n_envs=n, total_timesteps=steps,
                               eval_seeds=[FIRST_EVAL_SEED], checkpoint_every_steps=steps,
                               fleet_size=fleet)


def env_rate(kind: str, n: int, steps: int, fleet: int = 0, cpu: list | None = None,
             by_process: list | None = None) -> float:
    """Env steps/s of ``n`` envs of ``kind`` under uniformly random actions: episodes end
    (crash or time limit) and the VecEnv resets them, so resets are in the rate. Appends
    the CPU milliseconds per env step of every process of the run to ``cpu``, and per kind
    of process ({name: ms}) to ``by_process``."""
    cfg = recipe_config('env', kind, n, steps, fleet)
    venv = vec_env_factory(kind)(cfg, None)
    try:
        venv.seed(0)
        venv.reset()
        rng = np.random.default_rng(0)
        actions = rng.uniform(-1, 1, (max(1, steps // n), n, 4)).astype(np.float32)
        cpu_start, start = tree_cpu_by_process(), time.perf_counter()
        for a in actions:
            venv.step(a)
        wall, cpu_end = time.perf_counter() - start, tree_cpu_by_process()
        per_step = {name: 1e3 * (cpu_end[name] - cpu_start.get(name, 0.0)) / (len(actions) * n)
                    for name in cpu_end}
        if cpu is not None:
            cpu.append(sum(per_step.values()))
        if by_process is not None:
            by_process.append(per_step)
        return len(actions) * n / wall
    finally:
        venv.close()


def ppo_rate(recipe: str, kind: str, n: int, steps: int, fleet: int = 0) -> float:
    """PPO training steps/s (rollouts and updates; the evaluation at the end not counted)."""
    with tempfile.TemporaryDirectory() as tmp:
        run = train(recipe_config(recipe, kind, n, steps, fleet), Path(tmp), progress=False,
                    vec_env_factory=vec_env_factory(kind))
        return json.loads((run / 'eval.json').read_text())['train_steps_per_s']


def run_training_benchmarks(env_steps: int = 3000, ppo_steps: int = 8192, rounds: int = 3,
                            recipes=RECIPES, fleets: bool = False, cases=None) -> dict:
    """Print (as a Markdown table, with the load average) and return the medians of every
    case and recipe; ratios are to the first case, one in-process env. With ``fleets``, the
    fleet layouts and the in-process envs of the same vehicle counts too; ``cases`` (from
    :func:`parse_case`) replaces the table after its first row. With the env recipe, the CPU
    milliseconds per env step summed over every process of the run."""
    apply_ros_environment()
    table = (CASES[:1] + list(cases) if cases else
             CASES + (FLEET_CASES if fleets else []))
    cases, cpu, by_process = [], {}, {}
    for recipe in recipes:
        for label, kind, n, k in table:
            key = (recipe, label, n, k)
            if recipe == 'env':
                cpu[key], by_process[key] = [], []

                def case(kind=kind, n=n, k=k, key=key):
                    return env_rate(kind, n, env_steps, k, cpu[key], by_process[key])
            else:
                def case(recipe=recipe, kind=kind, n=n, k=k):
                    return ppo_rate(recipe, kind, n, ppo_steps, k)
            cases.append((key, case))
    load_before = os.getloadavg()
    medians = interleaved_medians(cases, rounds)
    load_after = os.getloadavg()
    print(f'load average {load_before[0]:.2f} before, {load_after[0]:.2f} after; '
          f'{rounds} interleaved rounds, medians; env {env_steps} steps, PPO {ppo_steps}')
    with_cpu = 'env' in recipes
    print('| case | envs | fleets x K | ' + ' | '.join(f'{r} steps/s | ratio' for r in recipes)
          + (' | CPU ms / env step | CPU ratio' if with_cpu else '') + ' |')
    print('|---|---:|---:|' + '---:|---:|' * (len(recipes) + with_cpu))
    first = table[0]
    for label, _, n, k in table:
        cells = []
        for recipe in recipes:
            rate = medians[(recipe, label, n, k)][0]
            reference = medians[(recipe,) + first[:1] + first[2:]][0]
            cells += [f'{rate:.0f}', f'{rate / reference:.2f}']
        if with_cpu:
            ms = float(np.median(cpu[('env', label, n, k)]))
            ref_ms = float(np.median(cpu[('env',) + first[:1] + first[2:]]))
            cells += [f'{ms:.2f}', f'{ms / ref_ms:.2f}']
        layout = f'{n // k} x {k}' if k else '-'
        print(f'| {label} | {n} | {layout} | ' + ' | '.join(cells) + ' |')
    if with_cpu:
        print('\nCPU ms per env step by process (env recipe, medians; all processes of a '
              'name summed):\n\n| case | envs | fleets x K | by process |\n|---|---:|---:|---|')
        for label, _, n, k in table:
            rounds_of = by_process[('env', label, n, k)]
            names = sorted({name for r in rounds_of for name in r},
                           key=lambda name: -np.median([r.get(name, 0.0) for r in rounds_of]))
            parts = [f'{name} {np.median([r.get(name, 0.0) for r in rounds_of]):.2f}'
                     for name in names]
            print(f'| {label} | {n} | {f"{n // k} x {k}" if k else "-"} | '
                  + ', '.join(parts) + ' |')
    return medians
