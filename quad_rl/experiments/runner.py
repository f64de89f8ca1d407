"""Running an experiment: each run a child process of its own (``quad-rl experiment --job``)
on a ROS domain of its own, ``--jobs`` at a time; Ctrl-C or SIGTERM stops them at a
checkpoint, and the same command later resumes only what is left. Writes the results of the
finished runs at the end."""

from __future__ import annotations

import dataclasses
import json
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np

from quad_rl.config import ConfigError, from_mapping
from quad_rl.learning.evaluation import SERIES
from quad_rl.experiments.figures import write_figures
from quad_rl.experiments.jobs import (RUN_DOMAINS, Pool, as_mapping, start_job,
                                      take_run_domain, write_job)
from quad_rl.experiments.plan import (ExperimentConfig, Run, experiment_dir, in_run_order,
                                      plan, select)
from quad_rl.experiments.results import episode_logs, write_results
from quad_rl.files import write_atomically
from quad_rl.learning.train_config import TrainConfig


# --- one run (a child process) -------------------------------------------------------------

def run_job(run_dir: Path, vec_env_factory=None) -> int:
    """Train (or resume) one run, then evaluate it under each condition not yet evaluated;
    ``vec_env_factory`` makes the training envs (see :func:`quad_rl.learning.training.train`)."""
    from quad_rl.processes import apply_ros_environment
    from quad_rl.learning.evaluation import evaluate
    from quad_rl.learning.training import request_stop, train

    spec = json.loads((run_dir / 'job.json').read_text())
    cfg = from_mapping(TrainConfig, spec['train'])
    signal.signal(signal.SIGINT, request_stop)
    signal.signal(signal.SIGTERM, request_stop)
    if cfg.graph != 'in-process':
        apply_ros_environment(announce=f'quad-rl experiment run {run_dir.name}')
    try:
        if not (run_dir / 'final.zip').exists():
            train(cfg, run_dir.parent, run_dir=run_dir, progress=False,
                  vec_env_factory=vec_env_factory)
        summaries = {}
        for condition, disturbance in spec['evaluations'].items():
            summary_path = run_dir / f'eval_{condition}.json'
            if not summary_path.exists():
                result = evaluate(run_dir / 'final.zip',
                                  dataclasses.replace(cfg, disturbance=disturbance),
                                  cfg.eval_seeds, vecnorm_path=run_dir / 'final_vecnormalize.pkl')
                _save_evaluation(result, run_dir, condition)
            summaries[condition] = json.loads(summary_path.read_text())
    except KeyboardInterrupt:
        return 130
    trained = json.loads((run_dir / 'eval.json').read_text())
    result = {'train_steps': trained['train_steps'], 'train_wall_s': trained['train_wall_s'],
              'train_steps_per_s': trained['train_steps_per_s'], 'conditions': summaries}
    write_atomically(run_dir / 'result.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(result, indent=2)))
    return 0


def _save_evaluation(result: dict, run_dir: Path, condition: str) -> None:
    """The per-step series (episodes x steps, NaN after a crash) to .npz, the rest to .json
    (written last: it marks the condition done)."""
    length = max(len(e['distance_m']) for e in result['episodes'])
    arrays = {}
    for name in SERIES:
        series = np.full((len(result['episodes']), length), np.nan)
        for i, e in enumerate(result['episodes']):
            series[i, :len(e[name])] = e[name]
        arrays[name] = series
    write_atomically(run_dir / f'eval_{condition}.npz',
                     lambda tmp: np.savez(open(tmp, 'wb'), **arrays))
    summary = {k: v for k, v in result.items() if k != 'episodes'}
    summary['crash_rate'] = result['crashes'] / len(result['episodes'])
    write_atomically(run_dir / f'eval_{condition}.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(summary, indent=2)))


# --- the grid (this process) ---------------------------------------------------------------

def run_experiment(exp: ExperimentConfig, budget_name: str, out: Path, jobs: int | None,
                   progress: bool = True, backend: str = 'local',
                   address: str | None = None, only: list[str] | None = None) -> int:
    """Run every unfinished run of the grid (of the variants ``only`` selects, see
    :func:`quad_rl.experiments.plan.select`), each its own process on its own ROS domain, then
    write the results of the whole grid, saying which runs finished. ``backend`` 'local':
    ``jobs`` at a time (default: the core count) on this host; 'ray': as Ray tasks on the
    cluster at ``address`` (a local instance when None), ``jobs`` at a time (default: the
    cluster's CPUs). 0: all finished; 130: interrupted (run
    the same command again to finish); 1: a run failed (its job.log says why)."""
    from tqdm import tqdm

    runs = plan(exp, budget_name, out)
    for run in runs:
        stored = run.directory / 'job.json'
        if stored.exists() and not _same_config(json.loads(stored.read_text())['train'],
                                                run.cfg):
            raise ConfigError(f'{stored} holds another config than {exp.name} asks for now: '
                              'delete that run folder or use another --out')
    pending = [run for run in in_run_order(select(exp, runs, only or [])) if not run.done()]
    if backend == 'ray':
        from quad_rl.experiments.ray_backend import RayPool
        pool = RayPool(address, jobs)
    else:
        pool = LocalPool(jobs or os.cpu_count() or 1)
    print(f'{exp.name} [{budget_name}]: {len(runs)} runs '
          f'({sum(run.done() for run in runs)} already finished), {len(pending)} to run'
          + (f' (--only {" ".join(only)})' if only else '')
          + f', {pool.describe()}, {exp.budgets[budget_name].steps} steps each')
    stopping: list[int] = []
    old = {s: signal.signal(s, lambda signum, _f: stopping.append(signum))
           for s in (signal.SIGINT, signal.SIGTERM)}
    bar = tqdm(total=len(pending), unit='run', disable=not (progress and pending))
    report = StudyReport(bar)
    try:
        failed = pool.run(pending, exp.evaluations, report, stopping)
    finally:
        bar.close()
        pool.close()
        for s, handler in old.items():
            signal.signal(s, handler)
    finished = [run for run in runs if run.done()]
    if finished:
        directory, logs = experiment_dir(exp, budget_name, out), episode_logs(runs)
        files = (write_results(exp, budget_name, runs, logs, directory)
                 + write_figures(exp, budget_name, runs, logs, directory))
        print(f'{len(finished)}/{len(runs)} runs finished; wrote ' + ', '.join(map(str, files)))
    if stopping:
        print(f'interrupted: {len(runs) - len(finished)} run(s) left; run the same command '
              'again to finish only those', file=sys.stderr)
        return 130
    return 1 if failed else 0


class StudyReport:
    """The study's progress bar: runs done of all, the training steps/s of the study (steps
    of the runs finished since it started, over the wall-clock time), a line per run."""

    def __init__(self, bar):
        self.bar, self.started, self.steps = bar, time.monotonic(), 0

    def write(self, line: str) -> None:
        self.bar.write(line)

    def finished(self, run: Run) -> None:
        result = json.loads((run.directory / 'result.json').read_text())
        self.steps += result['train_steps']
        self.bar.update(1)
        self.bar.set_postfix_str(
            f'{self.steps / max(time.monotonic() - self.started, 1e-9):.0f} steps/s')
        self.bar.write(f'  finished {run.variant_name} seed {run.seed}: {_headline(result)}')

    def failed(self, run: Run, why: str) -> None:
        self.bar.write(f'  FAILED {run.variant_name} seed {run.seed} ({why}): see '
                       f'{run.directory / "job.log"}')


class LocalPool(Pool):
    """Runs on this host, ``jobs`` child processes at a time, each holding a domain lease."""

    def __init__(self, jobs: int):
        self.jobs = jobs
        self.running: list[tuple[subprocess.Popen, Run, object]] = []
        self.waiting = False  # for a free domain: said once

    def describe(self) -> str:
        return f'{self.jobs} at a time'

    def in_flight(self) -> int:
        return len(self.running)

    def launch(self, run: Run, evaluations: dict, report: StudyReport) -> bool:
        lease = take_run_domain()
        if lease is None:
            if not self.waiting:
                report.write(f'  every ROS domain {RUN_DOMAINS.start}..{RUN_DOMAINS.stop - 1} '
                             'is taken by a run on this host: waiting for one')
            self.waiting = True
            return False
        self.waiting = False
        write_job(run, evaluations)
        self.running.append((start_job(run.directory, lease.domain), run, lease))
        return True

    def collect(self) -> list[tuple[Run, int | None, str]]:
        time.sleep(0.2)
        ended = []
        for entry in [e for e in self.running if e[0].poll() is not None]:
            self.running.remove(entry)
            proc, run, lease = entry
            lease.release()
            ended.append((run, proc.returncode, f'exit {proc.returncode}'))
        return ended

    def stop_all(self) -> None:
        for proc, _, _ in self.running:
            proc.send_signal(signal.SIGINT)

    def close(self) -> None:
        for proc, _, lease in self.running:
            proc.kill()
            proc.wait()
            lease.release()
        self.running.clear()


def _same_config(stored: dict, cfg: TrainConfig) -> bool:
    """Whether a run folder's stored config is ``cfg`` (fields added since it was written
    count as their defaults)."""
    try:
        return from_mapping(TrainConfig, stored) == from_mapping(TrainConfig, as_mapping(cfg))
    except ConfigError:
        return False


def _headline(result: dict) -> str:
    return ', '.join(f'{c} {s["mean_distance_last_5s_m"]:.3f} m ({s["crashes"]} crashed)'
                     for c, s in result['conditions'].items()) + \
        f'; {result["train_steps_per_s"]:.0f} steps/s'
