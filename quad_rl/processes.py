"""Child processes of a run and their supervision, ROS-free: each child in its own process
group, dying with its parent, stopped together at the end; the environment every child gets
(localhost-only DDS discovery, a domain of its own); and what a run does when one of its peers
is lost (:class:`NodeLost`, ``NODE_LOSS_POLICIES``)."""

from __future__ import annotations

import os
import random
import signal
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

from quad_rl.paths import config_dir

# What a lockstep env does when a peer node is lost (TrainConfig.on_node_loss).
NODE_LOSS_POLICIES = ('stop', 'wait', 'restart')


class NodeLost(RuntimeError):
    """A peer node of a lockstep graph went quiet (its process exited, or it stopped
    answering): ``nodes`` are the fully qualified names, e.g. ``['/quad_0/simulator']``."""

    def __init__(self, nodes: list[str], detail: str):
        self.nodes = list(nodes)
        self.detail = detail
        super().__init__(f'{", ".join(self.nodes)} went quiet: {detail}')


def ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """Environment variables for everything the project starts: localhost-only discovery, the
    fast-discovery Fast DDS profile, and a random domain unless one is given or set."""
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': os.environ.get('ROS_AUTOMATIC_DISCOVERY_RANGE',
                                                           'LOCALHOST'),
           'RMW_IMPLEMENTATION': 'rmw_fastrtps_cpp'}
    if domain_id is None:
        domain_id = int(os.environ.get('ROS_DOMAIN_ID') or random.randint(1, 101))
    env['ROS_DOMAIN_ID'] = str(domain_id)
    profile = config_dir() / 'fastdds_localhost.xml'
    if profile.exists():
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return env


def apply_ros_environment(domain_id: int | None = None) -> dict[str, str]:
    """Set ros_environment() in this process (before rclpy.init) and return it."""
    env = ros_environment(domain_id)
    os.environ.update(env)
    return env


def die_with_parent() -> None:
    """In the child: SIGTERM when the parent dies, however it dies (Linux prctl), so a
    crashed or killed launcher never leaves nodes behind."""
    import ctypes
    PR_SET_PDEATHSIG = 1
    ctypes.CDLL('libc.so.6', use_errno=True).prctl(PR_SET_PDEATHSIG, signal.SIGTERM)


def start_node_process(cmd: list[str], env: dict[str, str], log_dir: Path | None = None,
                       append: bool = False) -> subprocess.Popen:
    """Start one command as its own process group that dies with this process; its output
    goes to ``log_dir/<executable>.log`` (appended to, for a restart, when ``append``)."""
    out = subprocess.DEVNULL
    if log_dir is not None:
        log_dir.mkdir(parents=True, exist_ok=True)
        out = open(log_dir / f'{Path(cmd[0]).name}.log', 'ab' if append else 'wb')
    try:
        return subprocess.Popen(cmd, env=dict(os.environ, **env), stdout=out,
                                stderr=subprocess.STDOUT, start_new_session=True,
                                preexec_fn=die_with_parent)
    finally:
        if out is not subprocess.DEVNULL:
            out.close()  # the child holds its own copy


@contextmanager
def node_processes(commands: list[list[str]], env: dict[str, str], log_dir: Path | None = None):
    """Start each command as its own process group; on exit stop them all (SIGINT, then
    SIGKILL after 5 s) so no process outlives the run. The yielded list may be appended to
    (a restarted node): whatever it holds on exit is stopped."""
    procs = []
    try:
        for cmd in commands:
            procs.append(start_node_process(cmd, env, log_dir))
        yield procs
    finally:
        for proc in procs:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        deadline = time.monotonic() + 5.0
        for proc in procs:
            try:
                proc.wait(timeout=max(0.1, deadline - time.monotonic()))
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
