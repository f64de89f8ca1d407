"""Training with stable-baselines3 (PPO, SAC, A2C) on the hover env: the loop with its
progress bar, atomic checkpoints, the episode log and the final evaluation. The envs come from
a factory: in process here; the ROS side supplies the one over the graph."""

from __future__ import annotations

import dataclasses
import json
import os
import pickle
import random
import shutil
import sys
import threading
import time
from pathlib import Path
from typing import Any, Callable

import numpy as np
from stable_baselines3.common.callbacks import BaseCallback, CallbackList
from stable_baselines3.common.save_util import load_from_zip_file

from quad_rl.config import ConfigError, dump_yaml, first_line
from quad_rl.learning.evaluation import (SERIES, deterministic_act, evaluate, fly_and_score,
                                         in_process_env, plot_evaluation)
from quad_rl.files import write_atomically, write_together
from quad_rl.analysis.plots import plot_evaluations
from quad_rl.processes import NodeLost
from quad_rl.control.reward import weight_focus
from quad_rl.learning.train_config import TrainConfig, algorithm_class, warm_start_source

# Set by request_stop (a SIGTERM handler); training stops at its next step as on Ctrl-C.
STOP = threading.Event()
# One row per finished training episode (episodes.csv): the env metric beside the own reward.
EPISODE_COLUMNS = ('timesteps', 'env', 'length', 'reward_return', 'env_return',
                   'mean_distance_m', 'final_distance_m')
# One row per evaluation during training (evals.csv); train_wall_s leaves evaluations out.
EVAL_COLUMNS = ('timesteps', 'train_wall_s', 'mean_distance_last_5s_m', 'crashes',
                'mean_rotor_rpm')
# (cfg, log folder) -> the run's cfg.n_envs envs as one SB3 VecEnv: how train() gets its envs.
VecEnvFactory = Callable[[TrainConfig, Path], Any]


def in_process_vec_env(cfg: TrainConfig, log_dir: Path):
    """The envs of graph in-process: cfg.n_envs of the same task, seeded apart by the VecEnv
    (env i with seed + i)."""
    from stable_baselines3.common.vec_env import DummyVecEnv
    return DummyVecEnv([lambda: in_process_env(cfg) for _ in range(cfg.n_envs)])


def request_stop(*_) -> None:
    STOP.set()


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


class Envs:
    """A run's VecEnv stack, VecNormalize(VecMonitor(the factory's envs)), and what a checkpoint
    needs beyond the model to continue exactly where it was: each env's episode in flight (a
    record it replays, ``quad_rl.sim.hover_env.ReplayableEpisodes``), the monitor's and the
    normalization's running sums, and the Python, NumPy and torch generators."""

    def __init__(self, base, monitor, vecnorm):
        self.base, self.monitor, self.vecnorm = base, monitor, vecnorm
        self.top = vecnorm if vecnorm is not None else monitor

    @property
    def replayable(self) -> bool:
        return all(hasattr(e, 'replay_episode') for e in getattr(self.base, 'envs', [None]))

    def resume_state(self, timesteps: int, episode_sums: np.ndarray) -> dict:
        import torch
        m = self.monitor
        return {'timesteps': timesteps,
                'episodes': [env.episode_record() for env in self.base.envs],
                'monitor': (m.episode_returns.copy(), m.episode_lengths.copy(),
                            m.episode_count),
                'returns': None if self.vecnorm is None else self.vecnorm.returns.copy(),
                'episode_sums': episode_sums.copy(),
                'rng': (random.getstate(), np.random.get_state(), torch.get_rng_state())}

    def restore(self, state: dict, last_obs: np.ndarray) -> None:
        """Replay each env's episode in flight; it must come back to the observation the
        model continues from (``last_obs``, one row per env). Then the sums and the
        generators, last."""
        import torch
        for i, (env, record) in enumerate(zip(self.base.envs, state['episodes'])):
            obs = env.replay_episode(record)[None]
            if self.vecnorm is not None:
                obs = self.vecnorm.normalize_obs(obs)
            if not np.array_equal(obs[0], last_obs[i]):
                raise RuntimeError(f'env {i} did not come back to its checkpoint state on '
                                   'resume: expected the same task, simulator and reward '
                                   'configuration as the run that wrote it')
        m = self.monitor
        m.episode_returns, m.episode_lengths, m.episode_count = state['monitor']
        if self.vecnorm is not None:
            self.vecnorm.returns = state['returns']
        random.setstate(state['rng'][0])
        np.random.set_state(state['rng'][1])
        torch.set_rng_state(state['rng'][2])


class EpisodeLog:
    """Appends a row of EPISODE_COLUMNS to ``path`` for each finished training episode; on
    resuming, drops the rows written after the checkpoint it resumes from, so a curve never
    counts an episode twice."""

    def __init__(self, path: Path, resumed_at: int, n_envs: int,
                 sums: np.ndarray | None = None):
        rows = []
        if path.exists():
            lines = path.read_text().splitlines()[1:]
            rows = [r for r in lines if r and int(r.split(',')[0]) <= resumed_at]
        path.write_text(','.join(EPISODE_COLUMNS) + '\n' + ''.join(r + '\n' for r in rows))
        self._file = path.open('a')
        # env_return, distance sum, steps of each env's episode in flight (kept by a resume)
        self.sums = np.zeros((n_envs, 3)) if sums is None else sums.copy()

    def add(self, env: int, info: dict, timesteps: int) -> dict | None:
        """Count one step of ``env``; at the end of its episode, write the episode's row and
        return it (by EPISODE_COLUMNS)."""
        self.sums[env] += (info.get('env_reward', 0.0), info['distance_m'], 1)
        if 'episode' not in info:
            return None
        env_return, distance, steps = self.sums[env]
        row = dict(zip(EPISODE_COLUMNS, (timesteps, env, info['episode']['l'],
                                         info['episode']['r'], env_return, distance / steps,
                                         info['distance_m'])))
        self._file.write(f'{timesteps},{env},{row["length"]},{row["reward_return"]:.6g},'
                         f'{env_return:.6g},{row["mean_distance_m"]:.6g},'
                         f'{row["final_distance_m"]:.6g}\n')
        self._file.flush()
        self.sums[env] = 0.0
        return row

    def close(self) -> None:
        self._file.close()


class PeriodicEvaluation:
    """The policy as it trains, flown deterministically in process (bit-identical to the
    graph, which it leaves untouched) from the held-out starts every ``eval_every_steps``:
    a row of EVAL_COLUMNS in ``path`` each (rows after a resumed checkpoint dropped), and
    whether it hovers (``stop_distance_m``: no crash, mean distance below it)."""

    def __init__(self, cfg: TrainConfig, path: Path, resumed_at: int):
        self.cfg = cfg
        rows = []
        if path.exists():
            rows = [r for r in path.read_text().splitlines()[1:]
                    if r and int(r.split(',')[0]) <= resumed_at]
        path.write_text(','.join(EVAL_COLUMNS) + '\n' + ''.join(r + '\n' for r in rows))
        self.path = path
        # The best evaluation so far (fewest crashes, then the smallest distance): best.zip.
        self.best = min(((int(c), float(d)) for _, _, d, c, _ in
                         (r.split(',') for r in rows)), default=None)
        self.next = (resumed_at // cfg.eval_every_steps + 1) * cfg.eval_every_steps
        self.wall_s = 0.0  # spent evaluating, s

    def due(self, timesteps: int) -> bool:
        return timesteps >= self.next

    def run(self, model, vecnorm, timesteps: int, train_wall_s: float) -> dict:
        started = time.monotonic()
        # A fresh env each time: an env counts its episodes, and the disturbance of an episode
        # is seeded by that count, so a reused env would fly other gusts at every evaluation
        # (and a resumed run other ones than the run it continues).
        env = in_process_env(self.cfg)
        try:
            result = fly_and_score(env, deterministic_act(model, vecnorm), self.cfg.eval_seeds)
        finally:
            env.close()
        with self.path.open('a') as f:
            f.write(f'{timesteps},{train_wall_s:.3f},{result["mean_distance_last_5s_m"]:.6g},'
                    f'{result["crashes"]},{result["mean_rotor_rpm"]:.6g}\n')
        while self.next <= timesteps:
            self.next += self.cfg.eval_every_steps
        self.wall_s += time.monotonic() - started
        return result

    def improves(self, result: dict) -> bool:
        """Whether ``result`` is the best evaluation so far (then it becomes the best)."""
        score = (result['crashes'], result['mean_distance_last_5s_m'])
        if self.best is not None and score >= self.best:
            return False
        self.best = score
        return True

    def hovers(self, result: dict) -> bool:
        return bool(self.cfg.stop_distance_m and result['crashes'] == 0
                    and result['mean_distance_last_5s_m'] < self.cfg.stop_distance_m)


def record_weights(logger, weights: np.ndarray, q_values: np.ndarray) -> None:
    """An attention mode's weights of one step into the means TensorBoard gets: each
    evaluator's weight w_j, the weight on the one doing worst (also over the steps where the
    evaluators disagree only) and the entropy of the weights (reward.weight_focus; the
    weights are convex until the learned mode moves them)."""
    for i, w in enumerate(weights):
        logger.record_mean(f'reward/weight_{i}', float(w))
    worst, disagree, entropy = weight_focus(weights, q_values)
    logger.record_mean('reward/weight_on_worst', float(worst))
    if disagree:
        logger.record_mean('reward/weight_on_worst_disagree', float(worst))
    logger.record_mean('reward/weight_entropy', float(entropy))


RESUME_STATE = 'latest_resume.pkl'
REPLAY_BUFFER = 'latest_replay_buffer.pkl'


def write_checkpoint(directory: Path, model, envs: Envs, cfg: TrainConfig,
                     episode_sums: np.ndarray | None = None) -> None:
    """checkpoints/latest*: the model, its normalization, an off-policy replay buffer
    (``save_replay_buffer``) and, given the episode log's sums at a point where the state is
    whole (between rollouts), the resume state that continues the run bit for bit; without
    them a resume starts fresh episodes. Written together: where one file cannot be written
    (a full disk), the checkpoint before stays as it was."""
    resume = directory / RESUME_STATE
    files = [(directory / 'latest.zip', model.save)]
    if envs.vecnorm is not None:
        files.append((directory / 'latest_vecnormalize.pkl', envs.vecnorm.save))
    if cfg.save_replay_buffer and getattr(model, 'replay_buffer', None) is not None:
        files.append((directory / REPLAY_BUFFER, model.save_replay_buffer))
    with_state = episode_sums is not None and envs.replayable
    if with_state:
        state = pickle.dumps(envs.resume_state(model.num_timesteps, episode_sums))
        files.append((resume, lambda tmp: Path(tmp).write_bytes(state)))
    # All or nothing: a full disk leaves the checkpoint before whole.
    write_together(files)
    if not with_state:
        resume.unlink(missing_ok=True)


def not_written(timesteps: int, directory: Path, exc: OSError) -> str:
    return (f'checkpoint at step {timesteps} not written ({exc.strerror or exc}): '
            f'{directory} holds the one before')


def load_checkpoint(directory: Path, cfg: TrainConfig, envs: Envs):
    """(model, resume state) from checkpoints/latest*, or (None, None) without a checkpoint;
    the resume state is None where the checkpoint has none (then SB3 resets the envs)."""
    latest = directory / 'latest.zip'
    if not latest.exists():
        return None, None
    state = last_obs = None
    if (directory / RESUME_STATE).exists() and envs.replayable:
        state = pickle.loads((directory / RESUME_STATE).read_bytes())
        # The observation the checkpoint's model continues from, as SB3 saved it.
        saved, _, _ = load_from_zip_file(latest, device='cpu')
        if state['timesteps'] == saved['num_timesteps']:
            last_obs = saved['_last_obs']
        else:
            state = None  # written by another checkpoint than this model's (a crash between)
    model = algorithm_class(cfg.algo).load(str(latest), env=envs.top, device='cpu',
                                           force_reset=state is None)
    if (directory / REPLAY_BUFFER).exists() and getattr(model, 'replay_buffer', None) is not None:
        model.load_replay_buffer(str(directory / REPLAY_BUFFER))
    if state is not None:
        envs.restore(state, last_obs)
    return model, state


def warm_start(model, vecnorm, source: Path) -> None:
    """Load the final policy and optimizer of the run in ``source`` into ``model``, and its
    observation and return statistics into ``vecnorm`` (where normalizing)."""
    try:
        model.set_parameters(str(source / 'final.zip'), exact_match=True, device='cpu')
    except (ValueError, RuntimeError) as exc:  # another network shape (hyperparameters)
        raise ConfigError(f'init_from={str(source)!r} is invalid: its policy does not fit '
                          f'this run ({first_line(exc)})') from None
    if vecnorm is not None:
        saved = pickle.loads((source / 'final_vecnormalize.pkl').read_bytes())
        vecnorm.obs_rms, vecnorm.ret_rms = saved.obs_rms, saved.ret_rms


def read_episode_log(path: Path) -> np.ndarray:
    """episodes.csv (or evals.csv) as a structured array, named by its columns."""
    return np.genfromtxt(path, delimiter=',', names=True, ndmin=1)


class StopOnRequest(BaseCallback):
    """Ctrl-C's way in for a SIGTERM: after :func:`request_stop`, the next step raises
    KeyboardInterrupt, which :func:`train` turns into a checkpoint."""

    def _on_step(self) -> bool:
        if STOP.is_set():
            raise KeyboardInterrupt
        return True


class EpisodeLogger(BaseCallback):
    """episodes.csv (:class:`EpisodeLog`), the episode means and the attention's weights in
    TensorBoard, and the last episodes' final distances (for the progress bar).

    Args:
        path: the run's episodes.csv.
        sums: the resumed checkpoint's episodes in flight (EpisodeLog.sums), or None.
    """

    def __init__(self, path: Path, sums: np.ndarray | None = None):
        super().__init__()
        self.path, self._resumed_sums = path, sums
        self.log: EpisodeLog | None = None
        self.final_distances: list[float] = []

    @property
    def sums(self) -> np.ndarray:
        return self.log.sums

    def _on_training_start(self) -> None:
        self.log = EpisodeLog(self.path, self.model.num_timesteps, self.training_env.num_envs,
                              self._resumed_sums)

    def _on_step(self) -> bool:
        for env, info in enumerate(self.locals.get('infos', [])):
            if 'reward_weights' in info:
                record_weights(self.logger, info['reward_weights'], info['reward_q'])
            row = self.log.add(env, info, self.model.num_timesteps)
            if row is not None:
                for name in ('length', 'env_return', 'mean_distance_m', 'final_distance_m'):
                    self.logger.record_mean(f'episode/{name}', row[name])
                self.final_distances.append(info['distance_m'])
        return True

    def _on_training_end(self) -> None:
        self.log.close()


class ProgressBar(BaseCallback):
    """A tqdm bar of the steps with the last episode's reward and the mean final distance of
    the last 20 episodes; redrawn twice a second on a terminal, every 10 s into a log file.

    Args:
        total: the run's total steps.
        episodes: the run's EpisodeLogger (where the distances come from).
        enabled: False draws nothing.
    """

    def __init__(self, total: int, episodes: EpisodeLogger, enabled: bool = True):
        super().__init__()
        self.total, self.episodes, self.enabled = total, episodes, enabled
        self.bar = None

    def _on_training_start(self) -> None:
        from tqdm import tqdm
        self.bar = tqdm(total=self.total, initial=self.model.num_timesteps, unit='step',
                        disable=not self.enabled, dynamic_ncols=True,
                        mininterval=0.5 if sys.stderr.isatty() else 10.0)

    def _on_step(self) -> bool:
        self.bar.update(self.training_env.num_envs)
        infos = self.locals.get('infos', [])
        ended = [info for info in infos if 'episode' in info]
        if ended:
            self.bar.set_postfix(
                refresh=False, ep_reward=f'{ended[-1]["episode"]["r"]:.1f}',
                final_dist=f'{np.mean(self.episodes.final_distances[-20:]):.3f}m')
        return True

    def write(self, line: str) -> None:
        """A line above the bar (or on stdout when there is none)."""
        (self.bar.write if self.bar is not None else print)(line)

    def _on_training_end(self) -> None:
        self.bar.close()


class Checkpoints(BaseCallback):
    """checkpoints/latest* every ``every`` steps, written between rollouts (after the update,
    before the next step), where the state is whole: a resumed run continues from there bit
    for bit.

    Args:
        directory: the run's checkpoints/ folder.
        every: steps between checkpoints.
        envs: the run's VecEnv stack (its episodes in flight go into the resume state).
        cfg: the run's config.
        episodes: the run's EpisodeLogger (its sums go into the resume state).
    """

    def __init__(self, directory: Path, every: int, envs: Envs, cfg: TrainConfig,
                 episodes: EpisodeLogger):
        super().__init__()
        self.directory, self.every, self.envs, self.cfg = directory, every, envs, cfg
        self.episodes = episodes
        self.next = 0

    def _after(self, timesteps: int) -> int:
        return (timesteps // self.every + 1) * self.every

    def _on_training_start(self) -> None:
        self.next = self._after(self.model.num_timesteps)

    def _on_rollout_start(self) -> None:
        if self.model.num_timesteps >= self.next:
            try:
                write_checkpoint(self.directory, self.model, self.envs, self.cfg,
                                 self.episodes.sums)
            except OSError as exc:  # a full disk: stop, in one line
                raise RuntimeError(not_written(self.model.num_timesteps, self.directory,
                                               exc)) from None
            self.next = self._after(self.model.num_timesteps)

    def _on_step(self) -> bool:
        return True


class HoverEvaluation(BaseCallback):
    """Evaluations during training (:class:`PeriodicEvaluation`): evals.csv, best.zip for the
    best one so far, TensorBoard's eval/*, a line above the progress bar, and the early stop
    once the policy hovers (``stop_distance_m``).

    Args:
        cfg: the run's config (eval_every_steps, eval_seeds, stop_distance_m).
        run_dir: the run folder (evals.csv, best.zip).
        vecnorm: the run's VecNormalize, or None.
        bar: where the lines go.
    """

    def __init__(self, cfg: TrainConfig, run_dir: Path, vecnorm, bar: ProgressBar):
        super().__init__()
        self.cfg, self.run_dir, self.vecnorm, self.bar = cfg, run_dir, vecnorm, bar
        self.evals: PeriodicEvaluation | None = None
        self.started = 0.0
        self.stopped_early = False

    @property
    def wall_s(self) -> float:
        """Seconds spent in evaluations so far."""
        return self.evals.wall_s if self.evals is not None else 0.0

    def _on_training_start(self) -> None:
        self.started = time.monotonic()
        self.evals = PeriodicEvaluation(self.cfg, self.run_dir / 'evals.csv',
                                        self.model.num_timesteps)

    def _on_step(self) -> bool:
        if self.evals.due(self.model.num_timesteps):
            self.stopped_early = not self._evaluate()
            return not self.stopped_early
        return True

    def _evaluate(self) -> bool:
        """One evaluation; False (stop) once the policy hovers."""
        steps = self.model.num_timesteps
        wall = time.monotonic() - self.started - self.evals.wall_s
        result = self.evals.run(self.model, self.vecnorm, steps, wall)
        if self.evals.improves(result):
            save_atomically(self.model, self.vecnorm, self.run_dir, 'best')
        for name, value in (('mean_distance_last_5s_m', result['mean_distance_last_5s_m']),
                            ('crash_rate', result['crashes'] / len(result['episodes'])),
                            ('mean_rotor_rpm', result['mean_rotor_rpm'])):
            self.logger.record(f'eval/{name}', value)
        self.logger.dump(steps)
        self.bar.write(f'  {steps} steps, {wall:.0f} s: mean distance over the last 5 s '
                       f'{result["mean_distance_last_5s_m"]:.3f} m, crashes '
                       f'{result["crashes"]}/{len(result["episodes"])}')
        if self.evals.hovers(result):
            self.bar.write(f'  hovers (< {self.cfg.stop_distance_m:g} m, no crash): stopping')
            return False
        return True


def train(cfg: TrainConfig, out_root: Path, run_dir: Path | None = None,
          progress: bool = True, vec_env_factory: VecEnvFactory | None = None) -> Path:
    """Train in ``run_dir`` (default: a new folder under ``out_root``), continuing from its
    latest checkpoint if it has one; checkpoints every ``checkpoint_every_steps`` and on
    Ctrl-C; returns the run folder holding final.zip, eval.json and eval.png. The envs come
    from ``vec_env_factory``, by default in process; a graph run needs the ROS side's
    (``quad_rl.ros.lockstep_env.graph_vec_env``, which quad-rl passes)."""
    import torch
    from stable_baselines3.common.utils import set_random_seed
    from stable_baselines3.common.vec_env import VecMonitor, VecNormalize

    if vec_env_factory is None:
        if cfg.graph != 'in-process':
            raise ConfigError(f'graph={cfg.graph!r} needs the envs of the ROS side '
                              '(quad_rl.ros.lockstep_env.graph_vec_env): expected '
                              'graph=in-process or a vec_env_factory')
        vec_env_factory = in_process_vec_env
    torch.set_num_threads(cfg.torch_threads)
    set_random_seed(cfg.seed)
    run_dir = run_dir or run_dir_for(cfg, out_root)
    checkpoints = run_dir / 'checkpoints'
    # A resumed run goes on from its own checkpoint, not from init_from again.
    source = None if (checkpoints / 'latest.zip').exists() else warm_start_source(cfg)
    fresh = not run_dir.exists()
    run_dir.mkdir(parents=True, exist_ok=True)
    (run_dir / 'config.yaml').write_text(dump_yaml(dataclasses.asdict(cfg)))
    try:
        base = vec_env_factory(cfg, run_dir / 'logs')
    except BaseException:
        # No env (a node missing, a bad value): a new run folder holding only its config goes
        # (one with node logs stays, for what they say).
        if fresh and [p.name for p in run_dir.iterdir()] == ['config.yaml']:
            shutil.rmtree(run_dir)
        raise
    monitor = VecMonitor(base)
    monitor.seed(cfg.seed)
    vecnorm = None
    if cfg.normalize:
        norm_path = checkpoints / 'latest_vecnormalize.pkl'
        vecnorm = (VecNormalize.load(str(norm_path), monitor) if norm_path.exists()
                   else VecNormalize(monitor, gamma=cfg.hyperparameters.get('gamma', 0.99)))
    envs = Envs(base, monitor, vecnorm)
    venv = envs.top
    model, resumed = load_checkpoint(checkpoints, cfg, envs)
    if model is None:
        model = algorithm_class(cfg.algo)(
            'MlpPolicy', venv, seed=cfg.seed, device='cpu', tensorboard_log=str(run_dir / 'tb'),
            verbose=0, **cfg.hyperparameters)
        if source is not None:
            warm_start(model, vecnorm, source)

    episodes = EpisodeLogger(run_dir / 'episodes.csv',
                             None if resumed is None else resumed['episode_sums'])
    bar = ProgressBar(cfg.total_timesteps, episodes, enabled=progress)
    evaluation = HoverEvaluation(cfg, run_dir, vecnorm, bar) if cfg.eval_every_steps else None
    callback = CallbackList([StopOnRequest(), episodes, bar,
                             Checkpoints(checkpoints, cfg.checkpoint_every_steps, envs, cfg,
                                         episodes)] + ([evaluation] if evaluation else []))
    started = time.monotonic()
    try:
        model.learn(total_timesteps=max(0, cfg.total_timesteps - model.num_timesteps),
                    callback=callback, reset_num_timesteps=False, tb_log_name='run')
    except (KeyboardInterrupt, RuntimeError) as exc:
        # Mid-step: the checkpoint resumes with fresh episodes (no resume state).
        if isinstance(exc, NodeLost):  # a node of the graph went quiet (on_node_loss)
            write_checkpoint(checkpoints, model, envs, cfg)
            venv.close()
            raise
        # After a stop request, rclpy (whose signal handler also shuts the graph down) can
        # fail mid-call with a RuntimeError: that is the interrupt too.
        if isinstance(exc, RuntimeError) and not STOP.is_set():
            venv.close()
            raise
        try:
            write_checkpoint(checkpoints, model, envs, cfg)
        except OSError as exc:  # a full disk: the checkpoint before is still whole
            print(not_written(model.num_timesteps, checkpoints, exc), file=sys.stderr)
        venv.close()
        raise KeyboardInterrupt from None
    eval_wall_s = evaluation.wall_s if evaluation else 0.0
    wall_s = time.monotonic() - started - eval_wall_s
    # Stopped at an evaluation, the last step is not the model's yet: no resume state then.
    write_checkpoint(checkpoints, model, envs, cfg,
                     None if evaluation and evaluation.stopped_early else episodes.sums)
    final = save_atomically(model, vecnorm, run_dir, 'final')
    venv.close()
    result = evaluate(final, cfg, cfg.eval_seeds,
                      vecnorm_path=run_dir / 'final_vecnormalize.pkl')
    result.update(train_wall_s=wall_s, train_steps=int(model.num_timesteps),
                  train_steps_per_s=model.num_timesteps / max(wall_s, 1e-9),
                  eval_wall_s=eval_wall_s)
    summary = {k: v for k, v in result.items() if k != 'episodes'}
    summary['episodes'] = [{k: v for k, v in e.items() if k not in SERIES}
                           for e in result['episodes']]
    write_atomically(run_dir / 'eval.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))
    plot_evaluation(result, run_dir / 'eval.png',
                    f'{cfg.algo.upper()} hover, {model.num_timesteps} steps ({cfg.graph})')
    if cfg.eval_every_steps:
        plot_evaluations(read_episode_log(run_dir / 'evals.csv'), run_dir / 'evals.png',
                         f'{cfg.algo.upper()} hover ({cfg.graph}, {cfg.n_envs} envs): '
                         f'evaluations every {cfg.eval_every_steps} steps')
    os.sync()
    return run_dir
