"""One run of a study as a process: its job file, a ROS domain of this host for it, and the
child process (``quad-rl experiment --job``) that trains and evaluates it; and the loop that
keeps a backend's runs going. Both backends of the grid start runs through here."""

from __future__ import annotations

import dataclasses
import json
import os
import subprocess
import sys
from pathlib import Path

from quad_rl.experiments.plan import Run
from quad_rl.files import write_atomically
from quad_rl.learning.train_config import TrainConfig

# ROS domain ids for the runs: the other range ROS documents as safe on Linux, so runs never
# share a domain with the tests and tools that draw theirs from 1..101. Each run holds a
# DomainLease on its own, so no two runs on this host share one, whichever experiment they
# belong to (nor the shell's ROS_DOMAIN_ID): a run waits for a free domain rather than share
# one.
RUN_DOMAINS = range(215, 233)


def take_run_domain():
    """A DomainLease on a free domain of RUN_DOMAINS on this host (never the shell's
    ROS_DOMAIN_ID), or None when every one is taken."""
    from quad_rl.processes import DomainLease
    shell_domain = int(os.environ.get('ROS_DOMAIN_ID') or -1)  # never a graph of the user's
    return DomainLease.take(d for d in RUN_DOMAINS if d != shell_domain)


def write_job(run: Run, evaluations: dict) -> None:
    """The run's folder and its job.json: what the child process trains and evaluates."""
    run.directory.mkdir(parents=True, exist_ok=True)
    spec = {'train': as_mapping(run.cfg), 'evaluations': evaluations}
    write_atomically(run.directory / 'job.json',
                     lambda tmp: Path(tmp).write_text(json.dumps(spec)))


def start_job(run_dir: Path, domain: int) -> subprocess.Popen:
    """``quad-rl experiment --job run_dir`` as a child process in a session of its own on ROS
    domain ``domain``, its output appended to job.log; it dies with this process."""
    from quad_rl.processes import die_with_parent, ros_environment
    env = dict(os.environ, **ros_environment(domain), PYTHONUNBUFFERED='1')
    with open(run_dir / 'job.log', 'a') as log:
        return subprocess.Popen(
            [sys.executable, '-m', 'quad_rl.cli', 'experiment', '--job', str(run_dir)],
            stdout=log, stderr=subprocess.STDOUT, env=env, start_new_session=True,
            preexec_fn=die_with_parent)


def as_mapping(cfg: TrainConfig) -> dict:
    return json.loads(json.dumps(dataclasses.asdict(cfg)))


class Pool:
    """Where a study's runs go (a backend): at most ``jobs`` in flight. ``run`` starts the
    pending runs as room frees, reports each that ends, and on Ctrl-C / SIGTERM (``stopping``
    no longer empty) starts no more and asks those in flight to stop at a checkpoint; a
    backend says how to launch, collect and stop its runs."""

    jobs: int

    def describe(self) -> str:
        raise NotImplementedError

    def in_flight(self) -> int:
        raise NotImplementedError

    def launch(self, run: Run, evaluations: dict, report) -> bool:
        """Start ``run`` (its job file written); False when it cannot start yet."""
        raise NotImplementedError

    def collect(self) -> list[tuple[Run, int | None, str]]:
        """The runs that ended since the last call (waiting a moment for one), each with its
        exit status (None when it did not give one) and how to say it."""
        raise NotImplementedError

    def stop_all(self) -> None:
        """Ask every run in flight to stop at a checkpoint."""
        raise NotImplementedError

    def close(self) -> None:
        raise NotImplementedError

    def run(self, pending: list[Run], evaluations: dict, report, stopping: list) -> list[Run]:
        """Every pending run to its end (or its stop); the runs that failed."""
        failed, queue, asked = [], list(pending), False
        while queue or self.in_flight():
            if stopping and not asked:
                asked = True
                queue.clear()
                self.stop_all()
            while (queue and self.in_flight() < self.jobs
                   and self.launch(queue[0], evaluations, report)):
                queue.pop(0)
            for run, code, why in self.collect():
                if code == 0:
                    report.finished(run)
                elif not stopping:
                    failed.append(run)
                    report.failed(run, why)
        return failed
