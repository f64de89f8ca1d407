"""``quad-rl robustness``: trained policies and the cascaded PID flown from the same held-out
starts under a table of disturbance conditions, in process, through the same simulator and
disturbance code; per cell the mean distance to target over the last 5 s, the crash rate with
its Wilson interval, the mean rotor speed and the worst start. Writes robustness.csv,
robustness.md and robustness.png (a heat map)."""

from __future__ import annotations

import argparse
import dataclasses
import sys
from pathlib import Path
from typing import TYPE_CHECKING, Callable

import numpy as np

from quad_rl.config import ConfigError, require
from quad_rl.files import write_atomically, write_csv
from quad_rl.learning.pretrained import POLICIES as PRETRAINED, policy_onnx
from quad_rl.analysis.stats import wilson

if TYPE_CHECKING:  # the simulator and the learners are imported by what flies, not --help
    from quad_rl.sim.hover_env import HoverEnv
    from quad_rl.learning.train_config import TrainConfig

# Start seeds of the table: disjoint from the training envs' seeds (seed + env index, under
# 1000 in every shipped recipe and study), from the evaluation seeds (config.EVAL_SEEDS,
# 10000-10019, which evaluation during training and every study use) and from anything
# tuned on. A start seed also fixes the episode's disturbance seed (episode_seed of the
# simulator seed it draws).
FIRST_SEED = 30000


def _axis(model: str, strength: str, direction: str, **params) -> tuple[str, dict]:
    return f'{model}_{direction}_{strength}', {'models': [model], model: params}


def _conditions() -> list[tuple[str, dict]]:
    """(name, disturbance parameters) of every cell row, in table order: none; sine, square,
    random step and Gaussian at two strengths on x and on y; Dryden light and moderate, with
    and without the 1 - cos gust; ARMA wind; and a combination."""
    rows = [('none', {})]
    for strength, f in (('weak', 0.025), ('strong', 0.05)):
        for axis in ('x', 'y'):
            rows += [_axis('sine', strength, axis, amplitude_n=f, axis=axis),
                     _axis('square', strength, axis, amplitude_n=f, axis=axis),
                     _axis('random_step', strength, axis, amplitude_range_n=[-f, f],
                           axis=axis),
                     _axis('gaussian', strength, axis,
                           sigma_n=[f * 0.6 if axis == 'x' else 0.0,
                                    f * 0.6 if axis == 'y' else 0.0, 0.0])]
    for level, w20 in (('light', 15.0), ('moderate', 30.0)):
        for gust, amplitude in (('gust', [1.0, 0.0, 0.0]), ('no_gust', [0.0, 0.0, 0.0])):
            rows.append((f'dryden_{level}_{gust}',
                         {'models': ['dryden'],
                          'dryden': {'w20_kt': w20, 'gust_amplitude_mps': amplitude}}))
    rows.append(('arma_wind', {'models': ['arma_wind']}))
    rows.append(('combined', {'models': ['dryden', 'sine', 'gaussian'],
                              'dryden': {'w20_kt': 15.0}, 'sine': {'axis': 'y',
                                                                   'amplitude_n': 0.025},
                              'gaussian': {'sigma_n': [0.015, 0.015, 0.0]}}))
    return rows


CONDITIONS = _conditions()


def rotor_speed_task(task):
    """``task`` (a HoverTask) as one whose action is the four rotor speeds in rad/s, as the
    PID computes them: no scaling, so the simulator gets exactly the PID's command."""
    from quad_rl.sim.hover_env import HoverTask

    class RotorSpeedTask(HoverTask):
        def rotor_speeds_rad_s(self, action) -> np.ndarray:
            return np.asarray(action, dtype=float)
    return RotorSpeedTask(task.cfg, task.sim_cfg)


@dataclasses.dataclass
class Flyer:
    """A controller of the table: its name, its env under a disturbance, and how it acts
    (``act(env, observation) -> action``, ``on_reset()`` after each reset)."""

    name: str
    make_env: Callable[[dict], HoverEnv]
    act: Callable
    on_reset: Callable[[], None] | None = None


def flown_config(cfg: TrainConfig, disturbance: dict) -> TrainConfig:
    """``cfg`` as the table flies it: under ``disturbance``, on the nominal vehicle (a
    recipe's domain randomization is part of its training, not of the test)."""
    from quad_rl.sim.physics import RANDOMIZATIONS
    return dataclasses.replace(cfg, disturbance=disturbance, sim={
        k: v for k, v in cfg.sim.items() if k not in RANDOMIZATIONS})


def policy_flyer(run_dir: Path, label: str | None = None) -> Flyer:
    """The run's final policy in its own env (PolicyPilot: deterministic, its VecNormalize
    statistics applied); named ``label`` (default: the run folder's name)."""
    from quad_rl.learning.evaluation import in_process_env
    from quad_rl.control.pilot import PolicyPilot
    require((run_dir / 'final.zip').is_file(), 'run', str(run_dir),
            'a training run folder with final.zip')
    pilot = PolicyPilot(run_dir)
    return Flyer(label or run_dir.name,
                 lambda d: in_process_env(flown_config(pilot.cfg, d)),
                 lambda env, obs: pilot.act(obs))


def onnx_flyer(onnx_path: Path, label: str | None = None) -> tuple[Flyer, TrainConfig]:
    """A policy.onnx of ``quad-rl export`` (OnnxPilot, onnxruntime alone) in the env of its
    sidecar's task and simulator, and that env's training config (to fly the PID on);
    named ``label`` (default: the file's stem)."""
    from quad_rl.learning.evaluation import in_process_env
    from quad_rl.control.pilot import OnnxPilot
    from quad_rl.learning.train_config import TrainConfig
    pilot = OnnxPilot(onnx_path)
    cfg = TrainConfig(task=pilot.meta['task'], sim=pilot.meta['sim'])
    cfg.validate()
    return Flyer(label or Path(onnx_path).stem,
                 lambda d: in_process_env(flown_config(cfg, d)),
                 lambda env, obs: pilot.act(obs)), cfg


def still_air_summary(onnx: Path) -> str:
    """A pretrained policy's model-card line: the ONNX policy flown in process from the 20
    evaluation starts, in still air on the nominal vehicle (what its recipe evaluates on)."""
    from quad_rl.learning.evaluation import fly_and_score, in_process_env
    from quad_rl.learning.train_config import TrainConfig
    flyer, cfg = onnx_flyer(onnx)
    env = in_process_env(flown_config(cfg, {}))
    seeds = TrainConfig().eval_seeds
    try:
        result = fly_and_score(env, lambda obs: flyer.act(env, obs), seeds)
    finally:
        env.close()
    return (f'On the {len(seeds)} evaluation starts (seeds {seeds[0]}-{seeds[-1]}, still air, '
            f'nominal vehicle, in process): mean distance to target over the last 5 s '
            f'**{result["mean_distance_last_5s_m"]:.4f} m**, crashes '
            f'{result["crashes"]}/{len(seeds)}, mean rotor speed '
            f'{result["mean_rotor_rpm"]:.0f} rpm.')


def pid_flyer(cfg: TrainConfig) -> Flyer:
    """The cascaded PID on ``cfg``'s task and simulator: the same starts, physics,
    disturbances and episode ends as a policy of that config, its rotor speeds commanded as
    they are (rotor_speed_task)."""
    from quad_rl.learning.evaluation import in_process_env
    from quad_rl.control.pid_control import CascadedPid, PidConfig
    task, sim, _ = cfg.configs()
    pid = CascadedPid(PidConfig(target_position_m=list(task.target_position_m)), sim)

    def make_env(disturbance: dict) -> HoverEnv:
        env = in_process_env(flown_config(cfg, disturbance))
        env.task = rotor_speed_task(env.task)
        return env

    return Flyer('pid', make_env, lambda env, obs: pid.compute(env.sim.state), pid.reset)


def fly_table(flyers: list[Flyer], seeds, progress: bool = True) -> list[dict]:
    """One row per flyer and condition (the cell's statistics)."""
    from tqdm import tqdm
    from quad_rl.learning.evaluation import fly_and_score
    rows = []
    bar = tqdm(total=len(flyers) * len(CONDITIONS), unit='cell', disable=not progress)
    try:
        for flyer in flyers:
            for condition, disturbance in CONDITIONS:
                env = flyer.make_env(disturbance)
                try:
                    result = fly_and_score(env, _with_env(env, flyer.act), seeds,
                                           flyer.on_reset)
                finally:
                    env.close()
                rows.append(_cell(flyer.name, condition, result))
                bar.update(1)
    finally:
        bar.close()
    return rows


def _with_env(env, act: Callable) -> Callable:
    return lambda obs: act(env, obs)


def _cell(name: str, condition: str, result: dict) -> dict:
    episodes = result['episodes']
    crashes = result['crashes']
    lo, hi = wilson(crashes, len(episodes))
    worst = max(episodes, key=lambda e: (e['crashed'], e['distance_last_5s_m']))
    return {'policy': name, 'condition': condition,
            'distance_m': result['mean_distance_last_5s_m'],
            'crashes': crashes, 'episodes': len(episodes),
            'crash_rate': crashes / len(episodes), 'crash_rate_lo': lo, 'crash_rate_hi': hi,
            'rotor_rpm': result['mean_rotor_rpm'], 'worst_seed': worst['seed'],
            'worst_distance_m': worst['distance_last_5s_m'], 'worst_crashed': worst['crashed']}


def write_table(rows: list[dict], out: Path) -> list[Path]:
    """robustness.csv (every cell), robustness.md (distance and crashes per condition and
    policy) and robustness.png (the heat map of the distances, crashes marked)."""
    out.mkdir(parents=True, exist_ok=True)
    csv_path = out / 'robustness.csv'
    write_csv(csv_path, rows)
    policies = list(dict.fromkeys(r['policy'] for r in rows))
    cell = {(r['policy'], r['condition']): r for r in rows}
    n = rows[0]['episodes']
    lines = ['# Robustness', '',
             f'{n} starts per cell (seeds {FIRST_SEED}-{FIRST_SEED + n - 1}, used by nothing '
             'else). Each cell: mean distance to target over the last 5 s [m]; crashed starts '
             'of all, with the 95 % Wilson interval of the crash rate; the worst start '
             '(crashed first, then farthest).', '',
             '| condition | ' + ' | '.join(policies) + ' |', '|---|' + '---|' * len(policies)]
    for condition, _ in CONDITIONS:
        parts = []
        for policy in policies:
            r = cell[(policy, condition)]
            parts.append(f'{r["distance_m"]:.3f} m, {r["crashes"]}/{r["episodes"]} '
                         f'[{r["crash_rate_lo"]:.2f}, {r["crash_rate_hi"]:.2f}], worst '
                         f'{r["worst_seed"]}' + (' (crashed)' if r['worst_crashed'] else ''))
        lines.append(f'| {condition} | ' + ' | '.join(parts) + ' |')
    lines += ['', '![robustness](robustness.png)', '']
    md_path = out / 'robustness.md'
    write_atomically(md_path, lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    png_path = out / 'robustness.png'
    _plot(policies, cell, png_path)
    return [csv_path, md_path, png_path]


def _plot(policies: list[str], cell: dict, path: Path) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from matplotlib.colors import LogNorm
    names = [c for c, _ in CONDITIONS]
    distance = np.array([[cell[(p, c)]['distance_m'] for p in policies] for c in names])
    crash = np.array([[cell[(p, c)]['crash_rate'] for p in policies] for c in names])
    fig, ax = plt.subplots(figsize=(2.2 + 1.6 * len(policies), 0.32 * len(names) + 1.6),
                           constrained_layout=True)
    norm = LogNorm(vmin=max(1e-3, distance.min()), vmax=max(distance.max(), 2e-3))
    image = ax.imshow(np.maximum(distance, 1e-3), cmap='viridis_r', aspect='auto', norm=norm)
    for i in range(len(names)):
        for j in range(len(policies)):
            crashed = f'\n{crash[i, j]:.0%} crashed' if crash[i, j] > 0 else ''
            dark = norm(max(distance[i, j], 1e-3)) > 0.45  # dark cells get white text
            ax.text(j, i, f'{distance[i, j]:.3f} m{crashed}', ha='center', va='center',
                    fontsize=6, color='white' if dark else 'black')
    ax.set_xticks(range(len(policies)), policies, rotation=20, ha='right', fontsize=8)
    ax.set_yticks(range(len(names)), names, fontsize=7)
    fig.colorbar(image, ax=ax, label='mean distance over the last 5 s [m]')
    ax.set_title('distance to target, and the starts that crashed', fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(
        prog='quad-rl robustness', description='Fly trained policies (and the PID) from the '
        'same held-out starts under a table of disturbances; write a CSV, a Markdown table '
        'and a heat map.')
    parser.add_argument('runs', nargs='*', help='training run folders (each with final.zip '
                        'and config.yaml), policy.onnx files of quad-rl export, or the names '
                        'of pretrained policies (' + ', '.join(PRETRAINED) + ')')
    parser.add_argument('--pid', action='store_true', help='fly the cascaded PID too (on the '
                        "first run's task and simulator, or the defaults)")
    parser.add_argument('--labels', nargs='+', help='names for the runs in the table, in '
                        'order (default: the run folders\' names)')
    parser.add_argument('--seeds', type=int, default=20, help='starts per cell (default 20)')
    parser.add_argument('--out', default='runs/robustness', help='output folder (default: '
                        'runs/robustness)')
    args = parser.parse_args(argv)
    from quad_rl.learning.train_config import TrainConfig, load_train_config
    try:
        require(args.runs or args.pid, 'runs', args.runs, 'at least one run folder or --pid')
        require(args.seeds > 0, 'seeds', args.seeds, 'an integer > 0')
        labels = args.labels or [None] * len(args.runs)
        require(len(labels) == len(args.runs), 'labels', args.labels,
                f'one name for each of the {len(args.runs)} run(s)')
        flyers, configs = [], []
        for run, label in zip(args.runs, labels):
            if run.endswith('.onnx') or run in PRETRAINED:
                flyer, cfg = onnx_flyer(policy_onnx(run), label or Path(run).stem)
            else:
                flyer = policy_flyer(Path(run), label)
                cfg = load_train_config(Path(run) / 'config.yaml')
            flyers.append(flyer)
            configs.append(cfg)
        if args.pid:  # on the first run's task and simulator
            flyers.append(pid_flyer(configs[0] if configs else TrainConfig()))
        rows = fly_table(flyers, range(FIRST_SEED, FIRST_SEED + args.seeds))
        files = write_table(rows, Path(args.out))
    except ConfigError as exc:
        print(f'quad-rl robustness: error: {exc}', file=sys.stderr)
        return 2
    print(f'{len(flyers)} controller(s) x {len(CONDITIONS)} conditions x {args.seeds} starts; '
          'wrote ' + ', '.join(map(str, files)))
    return 0
