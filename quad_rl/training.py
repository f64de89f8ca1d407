"""Training and evaluation with stable-baselines3 (PPO, SAC, A2C) on the hover env: in
process, or over the ROS graph (composed or as processes). One YAML file configures a run."""

from __future__ import annotations

import dataclasses
import json
import os
import sys
import threading
import time
from pathlib import Path
from typing import Any

import numpy as np
import yaml

from quad_rl.config import ConfigError, field, from_mapping, require
from quad_rl.graph import NODE_LOSS_POLICIES, NodeLost
from quad_rl.hover_env import HoverEnv, HoverTaskConfig
from quad_rl.physics import SimConfig
from quad_rl.plots import write_atomically
from quad_rl.reward import RewardConfig

ALGOS = ('ppo', 'sac', 'a2c')
# Set by request_stop (a SIGTERM handler); training stops at its next step as on Ctrl-C.
STOP = threading.Event()
GRAPHS = ('in-process', 'composed', 'processes', 'external')
# Per-step series of an evaluated episode (left out of eval.json).
SERIES = ('distance_m', 'rotor_rpm')
# One row per finished training episode (episodes.csv): the env metric beside the own reward.
EPISODE_COLUMNS = ('timesteps', 'env', 'length', 'reward_return', 'env_return',
                   'mean_distance_m', 'final_distance_m')


@dataclasses.dataclass
class TrainConfig:
    """A training run (config/train_hover.yaml)."""

    algo: str = field('ppo', 'ppo, sac or a2c.')
    seed: int = field(0, 'Seeds Python, NumPy, torch and the envs.')
    total_timesteps: int = field(100000, 'Environment steps to train for.')
    graph: str = field('composed', 'in-process (no ROS), composed (one process, real topics), '
                       'processes (the installed node executables) or external (nodes '
                       'already running, e.g. from launch/train.launch.py).')
    n_envs: int = field(1, 'Parallel envs; over the graph each is a namespaced '
                        'simulator/reward pair (/quad_0, /quad_1, ...).')
    normalize: bool = field(True, 'VecNormalize observations and rewards.')
    checkpoint_every_steps: int = field(25000, 'Atomic checkpoint period, steps.')
    eval_seeds: list = field(list(range(10000, 10020)), 'Held-out evaluation seeds.')
    torch_threads: int = field(1, 'torch.set_num_threads (tiny networks are faster on one).')
    hyperparameters: dict = field({}, 'Keyword arguments of the SB3 algorithm.')
    task: dict = field({}, 'HoverTaskConfig overrides.')
    sim: dict = field({}, 'SimConfig overrides.')
    reward: dict = field({'mode': 'env'}, 'RewardConfig overrides.')
    disturbance: dict = field({}, "The disturbance node's parameters (config/disturbance.yaml "
                              'form); empty = no disturbance.')
    on_node_loss: str = field('stop', 'When a simulator, disturbance or reward node goes quiet '
                              'mid-episode (over the graph): stop (checkpoint, then exit with '
                              'an error naming the node), wait (cut the episode short and '
                              'wait node_wait_s for the node to be restarted, then go on from '
                              'a fresh episode) or restart (as wait, after restarting the '
                              'node processes the run started itself: graph processes).')
    node_wait_s: float = field(30.0, 'How long wait/restart wait for a lost node to answer '
                               'again, s; then training stops as with stop.')
    step_timeout_s: float = field(1.5, 'A step with no answer for this long, s, means a node '
                                  'went quiet if one does not answer a probe (or its process '
                                  'exited, which is seen at once); a normal step takes ~1 ms.')

    def validate(self) -> None:
        require(self.algo in ALGOS, 'algo', self.algo, f'one of {", ".join(ALGOS)}')
        require(self.graph in GRAPHS, 'graph', self.graph, f'one of {", ".join(GRAPHS)}')
        for name in ('total_timesteps', 'n_envs', 'checkpoint_every_steps', 'torch_threads'):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0, name, value, 'an integer > 0')
        require(len(self.eval_seeds) > 0, 'eval_seeds', self.eval_seeds, 'at least one seed')
        require(self.on_node_loss in NODE_LOSS_POLICIES, 'on_node_loss', self.on_node_loss,
                f'one of {", ".join(NODE_LOSS_POLICIES)}')
        require(isinstance(self.node_wait_s, (int, float)) and self.node_wait_s >= 0,
                'node_wait_s', self.node_wait_s, 'a value >= 0')
        require(isinstance(self.step_timeout_s, (int, float)) and self.step_timeout_s > 0,
                'step_timeout_s', self.step_timeout_s, 'a value > 0')
        require(all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                    for s in self.eval_seeds), 'eval_seeds', self.eval_seeds,
                'a list of integers >= 0')
        _, sim, _ = self.configs()
        # Checked here, not when the run starts: a bad value must not leave a run folder.
        if self.disturbance:
            from quad_rl.disturbances import build_disturbance, parse_ros_parameters
            try:
                build_disturbance(parse_ros_parameters(self.disturbance)[1], sim.ctrl_dt_s)
            except ConfigError as exc:
                raise ConfigError(f'disturbance.{exc}') from None
        if self.hyperparameters:
            import inspect
            own = {'self', 'policy', 'env', 'seed', 'device', 'tensorboard_log', 'verbose',
                   '_init_setup_model'}
            known = set(inspect.signature(algorithm_class(self.algo).__init__).parameters) - own
            for key, value in self.hyperparameters.items():
                if key not in known:
                    raise ConfigError(f'hyperparameters.{key} is not a known parameter of '
                                      f'{self.algo.upper()} (given {value!r}): expected one of '
                                      f'{", ".join(sorted(known))}')

    def configs(self) -> tuple[HoverTaskConfig, SimConfig, RewardConfig]:
        return (from_mapping(HoverTaskConfig, self.task, 'task'),
                from_mapping(SimConfig, self.sim, 'sim'),
                from_mapping(RewardConfig, self.reward, 'reward'))


def load_train_config(path: str | Path, overrides: dict[str, Any] | None = None) -> TrainConfig:
    try:
        data = yaml.safe_load(Path(path).read_text()) or {}
    except (OSError, yaml.YAMLError) as exc:
        raise ConfigError(f'cannot read training config {path}: {exc}'.splitlines()[0]) from None
    require(isinstance(data, dict), f'training config {path}', data,
            'a mapping of TrainConfig fields (algo: ppo, ...)')
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return from_mapping(TrainConfig, data)


def request_stop(*_) -> None:
    STOP.set()


def env_namespace(index: int) -> str:
    """The namespace of the index-th env's simulator/reward(/disturbance) nodes."""
    return f'/quad_{index}'


def make_env_factory(cfg: TrainConfig, index: int, graph: str | None = None, log_dir=None):
    task, sim, reward = cfg.configs()
    graph = graph or cfg.graph

    def make():
        disturbance = cfg.disturbance or None
        if graph == 'in-process':
            return HoverEnv(task, sim, reward, disturbance=disturbance)
        from quad_rl.nodes.lockstep_env import LockstepHoverEnv
        return LockstepHoverEnv(task, sim, reward, mode=graph, namespace=env_namespace(index),
                                log_dir=log_dir, disturbance=disturbance,
                                on_node_loss=cfg.on_node_loss, node_wait_s=cfg.node_wait_s,
                                step_timeout_s=cfg.step_timeout_s)
    return make


def algorithm_class(name: str):
    from stable_baselines3 import A2C, PPO, SAC
    return {'ppo': PPO, 'sac': SAC, 'a2c': A2C}[name]


def run_dir_for(cfg: TrainConfig, root: Path) -> Path:
    """CleanRL-style name: {task}__{algo}__{seed}__{time}."""
    return root / f'hover__{cfg.algo}__{cfg.seed}__{time.strftime("%Y%m%d-%H%M%S")}'


def save_atomically(model, vecnorm, directory: Path, name: str) -> Path:
    """Model (and normalization statistics) written to temp files and renamed into place, so
    a crash never leaves half a checkpoint."""
    directory.mkdir(parents=True, exist_ok=True)
    target = directory / f'{name}.zip'
    write_atomically(target, lambda tmp: model.save(tmp))
    if vecnorm is not None:
        write_atomically(directory / f'{name}_vecnormalize.pkl', lambda tmp: vecnorm.save(tmp))
    return target


def evaluate(policy_path: Path, cfg: TrainConfig, seeds, graph: str = 'in-process',
             vecnorm_path: Path | None = None) -> dict[str, Any]:
    """Fly the saved policy deterministically from each seed's start; report the mean
    distance to target over the last 5 s, the mean rotor speed and the crashes."""
    from stable_baselines3.common.vec_env import DummyVecEnv, VecNormalize
    algo = algorithm_class(cfg.algo)
    model = algo.load(str(policy_path), device='cpu')
    env = make_env_factory(cfg, 0, graph)()
    norm = None
    if vecnorm_path is not None and vecnorm_path.exists():
        norm = VecNormalize.load(str(vecnorm_path), DummyVecEnv([lambda: env]))
        norm.training, norm.norm_reward = False, False
    last_s = 5.0
    episodes = []
    try:
        for seed in seeds:
            obs, info = env.reset(seed=int(seed))
            distances, rpm, crashed = [info['distance_m']], [], False
            for _ in range(env.task.max_steps if hasattr(env, 'task') else 10**6):
                o = norm.normalize_obs(obs) if norm is not None else obs
                action, _ = model.predict(o, deterministic=True)
                obs, _, terminated, truncated, info = env.step(action)
                distances.append(info['distance_m'])
                rpm.append(info['mean_rotor_rpm'])
                if terminated:
                    crashed = True
                    break
                if truncated:
                    break
            tail = int(round(last_s * cfg.configs()[1].ctrl_freq_hz))
            episodes.append({'seed': int(seed), 'crashed': crashed,
                             'distance_last_5s_m': float(np.mean(distances[-tail:])),
                             'mean_rotor_rpm': float(np.mean(rpm)) if rpm else 0.0,
                             'distance_m': distances, 'rotor_rpm': rpm})
    finally:
        env.close()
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


class EpisodeLog:
    """Appends a row of EPISODE_COLUMNS to ``path`` for each finished training episode; on
    resuming, drops the rows written after the checkpoint it resumes from, so a curve never
    counts an episode twice."""

    def __init__(self, path: Path, resumed_at: int, n_envs: int):
        rows = []
        if path.exists():
            lines = path.read_text().splitlines()[1:]
            rows = [r for r in lines if r and int(r.split(',')[0]) <= resumed_at]
        path.write_text(','.join(EPISODE_COLUMNS) + '\n' + ''.join(r + '\n' for r in rows))
        self._file = path.open('a')
        self._sums = np.zeros((n_envs, 3))  # env_return, distance sum, steps

    def add(self, env: int, info: dict, timesteps: int) -> None:
        self._sums[env] += (info.get('env_reward', 0.0), info['distance_m'], 1)
        if 'episode' in info:
            env_return, distance, steps = self._sums[env]
            self._file.write(f'{timesteps},{env},{info["episode"]["l"]},'
                             f'{info["episode"]["r"]:.6g},{env_return:.6g},'
                             f'{distance / steps:.6g},{info["distance_m"]:.6g}\n')
            self._file.flush()
            self._sums[env] = 0.0

    def close(self) -> None:
        self._file.close()


def read_episode_log(path: Path) -> np.ndarray:
    """episodes.csv as a structured array (named by EPISODE_COLUMNS)."""
    return np.genfromtxt(path, delimiter=',', names=True, ndmin=1)


def train(cfg: TrainConfig, out_root: Path, run_dir: Path | None = None,
          progress: bool = True) -> Path:
    """Train in ``run_dir`` (default: a new folder under ``out_root``), continuing from its
    latest checkpoint if it has one; checkpoints every ``checkpoint_every_steps`` and on
    Ctrl-C; returns the run folder holding final.zip, eval.json and eval.png."""
    import torch
    from stable_baselines3.common.callbacks import BaseCallback
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import DummyVecEnv, VecMonitor, VecNormalize

    torch.set_num_threads(cfg.torch_threads)
    set_random_seed(cfg.seed)
    run_dir = run_dir or run_dir_for(cfg, out_root)
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'config.yaml').write_text(yaml.safe_dump(dataclasses.asdict(cfg)))
    venv = VecMonitor(DummyVecEnv([make_env_factory(cfg, i, log_dir=run_dir / 'logs')
                                   for i in range(cfg.n_envs)]))
    venv.seed(cfg.seed)
    vecnorm = None
    algo = algorithm_class(cfg.algo)
    latest = run_dir / 'checkpoints' / 'latest.zip'
    if cfg.normalize:
        norm_path = run_dir / 'checkpoints' / 'latest_vecnormalize.pkl'
        vecnorm = (VecNormalize.load(str(norm_path), venv) if norm_path.exists()
                   else VecNormalize(venv, gamma=cfg.hyperparameters.get('gamma', 0.99)))
        venv = vecnorm
    if latest.exists():
        model = algo.load(str(latest), env=venv, device='cpu')
    else:
        model = algo('MlpPolicy', venv, seed=cfg.seed, device='cpu',
                     tensorboard_log=str(run_dir / 'tb'), verbose=0, **cfg.hyperparameters)

    class Progress(BaseCallback):
        """tqdm bar with the live episode reward and distance; periodic checkpoints."""

        def _on_training_start(self) -> None:
            from tqdm import tqdm
            self.log = EpisodeLog(run_dir / 'episodes.csv', self.model.num_timesteps,
                                  self.training_env.num_envs)
            # Redrawn twice a second on a terminal, every 10 s into a log file.
            self.bar = tqdm(total=cfg.total_timesteps, initial=self.model.num_timesteps,
                            unit='step', disable=not progress, dynamic_ncols=True,
                            mininterval=0.5 if sys.stderr.isatty() else 10.0)
            self.distances: list[float] = []
            self.next_checkpoint = (self.model.num_timesteps // cfg.checkpoint_every_steps
                                    + 1) * cfg.checkpoint_every_steps

        def _on_step(self) -> bool:
            if STOP.is_set():
                raise KeyboardInterrupt
            self.bar.update(self.training_env.num_envs)
            for env, info in enumerate(self.locals.get('infos', [])):
                self.log.add(env, info, self.model.num_timesteps)
                if 'episode' in info:
                    self.distances.append(info['distance_m'])
                    self.bar.set_postfix(
                        refresh=False, ep_reward=f'{info["episode"]["r"]:.1f}',
                        final_dist=f'{np.mean(self.distances[-20:]):.3f}m')
            if self.model.num_timesteps >= self.next_checkpoint:
                save_atomically(self.model, vecnorm, run_dir / 'checkpoints', 'latest')
                self.next_checkpoint += cfg.checkpoint_every_steps
            return True

        def _on_training_end(self) -> None:
            self.bar.close()
            self.log.close()

    started = time.monotonic()
    try:
        model.learn(total_timesteps=max(0, cfg.total_timesteps - model.num_timesteps),
                    callback=Progress(), reset_num_timesteps=False, tb_log_name='run')
    except (KeyboardInterrupt, RuntimeError) as exc:
        if isinstance(exc, NodeLost):  # a node of the graph went quiet (on_node_loss)
            save_atomically(model, vecnorm, run_dir / 'checkpoints', 'latest')
            venv.close()
            raise
        # After a stop request, rclpy (whose signal handler also shuts the graph down) can
        # fail mid-call with a RuntimeError: that is the interrupt too.
        if isinstance(exc, RuntimeError) and not STOP.is_set():
            venv.close()
            raise
        save_atomically(model, vecnorm, run_dir / 'checkpoints', 'latest')
        venv.close()
        raise KeyboardInterrupt from None
    wall_s = time.monotonic() - started
    save_atomically(model, vecnorm, run_dir / 'checkpoints', 'latest')
    final = save_atomically(model, vecnorm, run_dir, 'final')
    venv.close()
    result = evaluate(final, cfg, cfg.eval_seeds,
                      vecnorm_path=run_dir / 'final_vecnormalize.pkl')
    result.update(train_wall_s=wall_s, train_steps=int(model.num_timesteps),
                  train_steps_per_s=model.num_timesteps / max(wall_s, 1e-9))
    summary = {k: v for k, v in result.items() if k != 'episodes'}
    summary['episodes'] = [{k: v for k, v in e.items() if k not in SERIES}
                           for e in result['episodes']]
    write_atomically(run_dir / 'eval.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))
    plot_evaluation(result, run_dir / 'eval.png',
                    f'{cfg.algo.upper()} hover, {model.num_timesteps} steps ({cfg.graph})')
    os.sync()
    return run_dir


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
        from quad_rl.hover_env import HoverTask
        self.task = HoverTask(task_cfg, sim_cfg)
        self.model = algorithm_class(self.cfg.algo).load(str(policy), device='cpu')
        norm_path = run_dir / 'final_vecnormalize.pkl'
        self._norm = None
        if norm_path.exists():
            import pickle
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
