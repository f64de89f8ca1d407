"""Child processes of a run and their supervision, ROS-free: each child in its own process
group, dying with its parent, stopped together at the end; the environment every child gets
(localhost-only DDS discovery unless told to cross hosts, a domain of its own,
:class:`DomainLease` where it must be the host's only user of it); and what a run does when
one of its peers is lost (:class:`NodeLost`, ``NODE_LOSS_POLICIES``)."""

from __future__ import annotations

import fcntl
import os
import random
import signal
import subprocess
import time
from contextlib import contextmanager
from pathlib import Path

from quad_rl.config import ConfigError, require
from quad_rl.hosts import PEERS_VARIABLE, configured_peers, hosts_profile
from quad_rl.paths import config_dir

# What a lockstep env does when a peer node is lost (TrainConfig.on_node_loss).
NODE_LOSS_POLICIES = ('stop', 'wait', 'restart')
# The domain ids ros_environment() draws from: the lower range that ROS documents as safe on
# Linux. The tests lease theirs from it (DomainLease); experiment runs use the upper one.
RANDOM_DOMAINS = range(1, 102)


class NodeLost(RuntimeError):
    """A peer node of a lockstep graph went quiet (its process exited, or it stopped
    answering): ``nodes`` are the fully qualified names, e.g. ``['/quad_0/simulator']``."""

    def __init__(self, nodes: list[str], detail: str):
        self.nodes = list(nodes)
        self.detail = detail
        super().__init__(f'{", ".join(self.nodes)} went quiet: {detail}')


def ros_environment(domain_id: int | None = None, choose_domain: bool = True
                    ) -> dict[str, str]:
    """Environment variables for everything the project starts: localhost-only discovery, the
    fast-discovery Fast DDS profile, the RMW, and a random domain, unless given or set.
    Whatever of them the environment sets is kept (a graph started by hand there must be
    found). ``choose_domain=False`` (joining an existing graph): with no ROS_DOMAIN_ID set,
    none is added, so rclpy uses domain 0 as every node started without one does. Crossing
    hosts is explicit (quad_rl.hosts, ``QUAD_RL_PEERS``): then SUBNET discovery with the
    peers' profile, in the domain that must be set (the same on every host)."""
    peers = configured_peers()
    if peers and domain_id is None and not os.environ.get('ROS_DOMAIN_ID'):
        raise ConfigError(f'ROS_DOMAIN_ID is not set: across hosts ({PEERS_VARIABLE}) every '
                          'host must use the same domain, expected e.g. ROS_DOMAIN_ID=42')
    env = {'ROS_AUTOMATIC_DISCOVERY_RANGE': 'SUBNET' if peers else os.environ.get(
               'ROS_AUTOMATIC_DISCOVERY_RANGE', 'LOCALHOST'),
           'RMW_IMPLEMENTATION': os.environ.get('RMW_IMPLEMENTATION') or 'rmw_fastrtps_cpp'}
    if domain_id is None and os.environ.get('ROS_DOMAIN_ID'):
        text = os.environ['ROS_DOMAIN_ID']
        require(text.strip().isdigit(), 'ROS_DOMAIN_ID', text, 'an integer domain id')
        domain_id = int(text)
    if domain_id is None and choose_domain:
        domain_id = random.choice(RANDOM_DOMAINS)
    if domain_id is not None:
        env['ROS_DOMAIN_ID'] = str(domain_id)
    profile = hosts_profile(peers) if peers else config_dir() / 'fastdds_localhost.xml'
    if os.environ.get('FASTRTPS_DEFAULT_PROFILES_FILE') and not peers:
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = os.environ['FASTRTPS_DEFAULT_PROFILES_FILE']
    elif profile.exists():
        env['FASTRTPS_DEFAULT_PROFILES_FILE'] = str(profile)
    return env


class DomainLease:
    """A ROS domain id that no other lease on this host holds while this one is open: an
    exclusive ``flock`` on ``/tmp/quad_rl-ros-domain-<id>.lock`` (the host's /tmp, not TMPDIR,
    which differs between sessions). The kernel drops the lock when the holder closes it or
    dies, so a killed holder never leaves a domain taken. A random draw alone lets two
    processes pick the same domain, and then graphs with the same names cross."""

    def __init__(self, domain: int, fd: int):
        self.domain = domain
        self._fd = fd

    @classmethod
    def take(cls, domains, lock_dir: Path = Path('/tmp')) -> 'DomainLease | None':
        """A lease on one of ``domains`` (tried in random order), or None if all are held."""
        candidates = list(domains)
        random.SystemRandom().shuffle(candidates)
        for domain in candidates:
            fd = _open_lock_file(lock_dir / f'quad_rl-ros-domain-{domain}.lock')
            if fd is None:
                continue
            try:
                fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
            except BlockingIOError:
                os.close(fd)
                continue
            return cls(domain, fd)
        return None

    def release(self) -> None:
        if self._fd is not None:
            os.close(self._fd)
            self._fd = None


def _open_lock_file(path: Path) -> int | None:
    """Open (creating it if needed) a lock file that another user may have created: read-only,
    without O_CREAT on an existing file (fs.protected_regular refuses that in /tmp), readable
    by all; None if another user's file cannot be read (its domain counts as held)."""
    try:
        return os.open(path, os.O_RDONLY)
    except FileNotFoundError:
        pass
    except PermissionError:
        return None
    try:
        fd = os.open(path, os.O_RDONLY | os.O_CREAT | os.O_EXCL, 0o644)
    except FileExistsError:  # created meanwhile by another process
        return _open_lock_file(path)
    os.fchmod(fd, 0o644)  # whatever the umask
    return fd


def apply_ros_environment(domain_id: int | None = None, choose_domain: bool = True,
                          announce: str | None = None) -> dict[str, str]:
    """Set ros_environment() in this process (before rclpy.init) and return it. With
    ``announce`` (the command's name) print where the graph is, so that ``ros2 topic echo``,
    RViz or Foxglove can be pointed at it."""
    drawn = domain_id is None and not os.environ.get('ROS_DOMAIN_ID') and choose_domain
    env = ros_environment(domain_id, choose_domain)
    os.environ.update(env)
    if announce:
        domain = env.get('ROS_DOMAIN_ID')
        how = ('drawn at random; set ROS_DOMAIN_ID to choose it' if drawn
               else 'ROS_DOMAIN_ID unset: the default' if domain is None
               else 'from ROS_DOMAIN_ID' if domain_id is None else 'given')
        print(f'{announce}: ROS 2 domain {domain or 0} ({how}), '
              f'{env["RMW_IMPLEMENTATION"]}, discovery range '
              f'{env["ROS_AUTOMATIC_DISCOVERY_RANGE"]}', flush=True)
    return env


PARENT_PID_ENV = 'QUAD_RL_PARENT_PID'
"""The launcher's pid, set in each node process it starts: a node stops once that process is
gone, however it went (quad_rl.ros.runtime.watch_stop)."""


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
        return subprocess.Popen(cmd, env={**os.environ, **env, PARENT_PID_ENV: str(os.getpid())},
                                stdout=out,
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
