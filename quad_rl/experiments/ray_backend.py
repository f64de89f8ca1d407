"""The experiment grid on Ray (``quad-rl experiment --backend ray``): each run a Ray task of
one CPU, on a local Ray instance or a cluster. A task does on its worker's host what the local
backend does on this one: it takes a ROS domain free on that host, starts the run's child
process (``quad-rl experiment --job``) and waits for it. The run folders live in the study
folder, which every node must see at the same path (shared storage): a run that a dead
worker leaves behind is retried by Ray on any node and resumes from the checkpoint its folder
holds, and the driver reads every result where it was written."""

from __future__ import annotations

import os
import signal
import time
from pathlib import Path

from quad_rl.config import ConfigError
from quad_rl.experiments.jobs import Pool, start_job, take_run_domain, write_job
from quad_rl.experiments.plan import Run

# How many times Ray starts a run again whose worker died (the run resumes from its
# checkpoint); a run whose own process fails is not retried: its job.log says why.
RETRIES = 2
# The file in a run's folder that tells its task to stop the run at a checkpoint: the driver
# writes it on Ctrl-C / SIGTERM, and removes it before it submits the run and once it ended.
STOP_FILE = 'stop'
POLL_S = 0.2
# Where Ray keeps the token of the clusters started on this host (token authentication).
TOKEN = Path.home() / '.ray' / 'auth_token'


def run_task(run_dir: str) -> int:
    """One run, on the worker: the exit status of its child process (130 when stopped)."""
    import ray
    directory = Path(run_dir)
    stop = directory / STOP_FILE
    while (lease := take_run_domain()) is None:  # every run domain of this host taken
        if stop.exists():
            return 130
        time.sleep(POLL_S)
    try:
        if stop.exists():
            return 130
        node = ray.get_runtime_context().get_node_id()
        with open(directory / 'job.log', 'a') as log:
            log.write(f'ray node {node} ({ray.util.get_node_ip_address()}), ROS domain '
                      f'{lease.domain}\n')
        proc = start_job(directory, lease.domain)
        try:
            while proc.poll() is None:
                if stop.exists():
                    proc.send_signal(signal.SIGINT)  # it checkpoints, then exits 130
                    return proc.wait()
                time.sleep(POLL_S)
        except KeyboardInterrupt:  # the task was cancelled
            proc.send_signal(signal.SIGINT)
            return proc.wait()
        return proc.returncode
    finally:
        lease.release()


class RayPool(Pool):
    """Runs as Ray tasks, at most ``jobs`` in flight (default: the cluster's CPUs)."""

    def __init__(self, address: str | None, jobs: int | None):
        try:
            import ray
        except ImportError:
            raise ConfigError('backend ray needs the ray package: pip install "ray==2.60.0" '
                              '(the README set-up installs it)') from None
        self.ray = ray
        if address and 'RAY_AUTH_MODE' not in os.environ and TOKEN.exists():
            # What `ray start` does: a cluster started where a token exists wants it.
            os.environ['RAY_AUTH_MODE'] = 'token'
        # Without an address, a new local instance ('local': never a cluster that
        # /tmp/ray remembers), without its dashboard (it needs ray[default]); a cluster's
        # dashboard is printed when it has one.
        options = ({'address': address} if address
                   else {'address': 'local', 'include_dashboard': False})
        try:
            context = ray.init(log_to_driver=False, **options)
        except ConnectionError as exc:
            raise ConfigError(f'address {address!r}: no Ray cluster answers there ({exc})') \
                from None
        self.address, self.dashboard = address, getattr(context, 'dashboard_url', None)
        cpus = int(ray.cluster_resources().get('CPU', 1))
        self.jobs = jobs or cpus
        self.nodes = len([n for n in ray.nodes() if n.get('Alive')])
        self.task = ray.remote(num_cpus=1, max_retries=RETRIES)(run_task)
        self.flying: dict = {}  # Ray object ref -> its run

    def describe(self) -> str:
        where = (f'the Ray cluster at {self.address}' if self.address
                 else 'a local Ray instance')
        dashboard = f', dashboard http://{self.dashboard}' if self.dashboard else ''
        return f'{self.jobs} at a time on {where} ({self.nodes} node(s){dashboard})'

    def in_flight(self) -> int:
        return len(self.flying)

    def launch(self, run: Run, evaluations: dict, report) -> bool:
        write_job(run, evaluations)
        (run.directory / STOP_FILE).unlink(missing_ok=True)
        self.flying[self.task.remote(str(run.directory))] = run
        return True

    def collect(self) -> list[tuple[Run, int | None, str]]:
        ray = self.ray
        done, _ = ray.wait(list(self.flying), num_returns=1, timeout=POLL_S)
        ended = []
        for ref in done:
            run = self.flying.pop(ref)
            try:
                code = ray.get(ref)
            except ray.exceptions.RayError as exc:  # retries spent, or the node gone
                code, why = None, f'{type(exc).__name__}: {str(exc).splitlines()[0]}'
            else:
                why = f'exit {code}'
            (run.directory / STOP_FILE).unlink(missing_ok=True)
            ended.append((run, code, why))
        return ended

    def stop_all(self) -> None:
        for run in self.flying.values():
            (run.directory / STOP_FILE).touch()

    def close(self) -> None:
        self.ray.shutdown()
