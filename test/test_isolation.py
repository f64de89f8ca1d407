"""Isolation: everything the project starts discovers on localhost only, a domain lease is the
host's only holder of its domain, and two graphs in different ROS domains, with the same node
names and namespaces, run side by side without seeing each other: each gives exactly the
rollout of its own seed. In one domain the same checks fail (the negative control)."""

from __future__ import annotations

import os
import subprocess
import sys
from pathlib import Path

import numpy as np
import pytest

pytest.importorskip('rclpy')

from quad_rl.config import ConfigError  # noqa: E402
from quad_rl.paths import share_dir  # noqa: E402
from quad_rl.experiments.jobs import RUN_DOMAINS  # noqa: E402
from quad_rl.processes import (RANDOM_DOMAINS, DomainLease, apply_ros_environment,  # noqa: E402
                               node_processes, ros_environment)
from quad_rl.sim.hover_env import HoverTaskConfig  # noqa: E402
from ros_domains import lease_domain  # noqa: E402

ROS_VARIABLES = ('ROS_AUTOMATIC_DISCOVERY_RANGE', 'ROS_DOMAIN_ID', 'ROS_STATIC_PEERS',
                 'FASTRTPS_DEFAULT_PROFILES_FILE', 'RMW_IMPLEMENTATION', 'QUAD_RL_PEERS')


def environ_of(pid: int) -> dict[str, str]:
    """The environment a process was started with (/proc/<pid>/environ)."""
    raw = Path(f'/proc/{pid}/environ').read_bytes()
    return dict(item.split('=', 1) for item in raw.decode(errors='replace').split('\0')
                if '=' in item)


def children_of(pid: int) -> list[int]:
    """Direct children of ``pid`` (the parent pid field of /proc/*/stat)."""
    found = []
    for stat in Path('/proc').glob('[0-9]*/stat'):
        try:
            fields = stat.read_text().rsplit(')', 1)[1].split()
        except OSError:
            continue
        if int(fields[1]) == pid:
            found.append(int(stat.parent.name))
    return found


@pytest.fixture
def clean_ros_environment(monkeypatch):
    """No ROS discovery settings inherited from the shell: what the project picks by itself."""
    for key in ROS_VARIABLES:
        monkeypatch.delenv(key, raising=False)
    return dict(os.environ)


def test_ros_environment_defaults_to_localhost_discovery_and_a_random_domain(
        clean_ros_environment, monkeypatch):
    envs = [ros_environment() for _ in range(30)]
    for env in envs:
        assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
        assert 1 <= int(env['ROS_DOMAIN_ID']) <= 101
        assert env['RMW_IMPLEMENTATION'] == 'rmw_fastrtps_cpp'
        profile = Path(env['FASTRTPS_DEFAULT_PROFILES_FILE'])
        assert profile.is_file() and 'initialAnnouncements' in profile.read_text()
    assert len({env['ROS_DOMAIN_ID'] for env in envs}) > 1
    assert ros_environment(domain_id=7)['ROS_DOMAIN_ID'] == '7'
    # A domain the user set is kept; so is a discovery range the user chose on purpose.
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    assert ros_environment()['ROS_DOMAIN_ID'] == '42'
    monkeypatch.setenv('ROS_AUTOMATIC_DISCOVERY_RANGE', 'SUBNET')
    assert ros_environment()['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET'
    monkeypatch.delenv('ROS_AUTOMATIC_DISCOVERY_RANGE')
    assert apply_ros_environment()['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    assert os.environ['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'


def test_node_processes_start_with_the_ros_environment(clean_ros_environment, tmp_path):
    env = ros_environment()
    sleeper = [sys.executable, '-c', 'import time; time.sleep(30)']
    with node_processes([sleeper, sleeper], env, tmp_path) as procs:
        for proc in procs:
            started = environ_of(proc.pid)
            assert {k: started.get(k) for k in env} == env
    assert all(proc.poll() is not None for proc in procs)


def test_a_domain_lease_is_the_hosts_only_one_until_released_or_its_holder_dies(tmp_path):
    leases = [DomainLease.take(range(5, 8), lock_dir=tmp_path) for _ in range(3)]
    assert sorted(lease.domain for lease in leases) == [5, 6, 7]
    assert DomainLease.take(range(5, 8), lock_dir=tmp_path) is None  # all held
    leases[0].release()
    again = DomainLease.take(range(5, 8), lock_dir=tmp_path)
    assert again.domain == leases[0].domain
    # Held by another process: taken only once that process is gone, however it died.
    holder = subprocess.Popen(
        [sys.executable, '-c', 'import sys, time; from pathlib import Path; '
         'from quad_rl.processes import DomainLease; '
         f'lease = DomainLease.take([9], lock_dir=Path({str(tmp_path)!r})); '
         'print(lease.domain, flush=True); time.sleep(60)'], stdout=subprocess.PIPE, text=True)
    try:
        assert holder.stdout.readline().strip() == '9'
        assert DomainLease.take([9], lock_dir=tmp_path) is None
    finally:
        holder.kill()
        holder.wait()
    assert DomainLease.take([9], lock_dir=tmp_path).domain == 9


def test_a_test_holds_its_domain_and_experiment_runs_use_another_range(ros_env):
    assert DomainLease.take([int(ros_env['ROS_DOMAIN_ID'])]) is None
    assert not set(RUN_DOMAINS) & set(RANDOM_DOMAINS)


def test_the_users_rmw_profile_and_domain_are_kept_and_a_joining_run_adds_none(
        clean_ros_environment, monkeypatch, capsys):
    env = ros_environment(choose_domain=False)
    assert 'ROS_DOMAIN_ID' not in env  # rclpy's default, domain 0, as nodes started by hand
    assert apply_ros_environment(choose_domain=False, announce='x') == env
    assert capsys.readouterr().out.startswith('x: ROS 2 domain 0 (ROS_DOMAIN_ID unset')
    monkeypatch.delenv('ROS_DOMAIN_ID', raising=False)
    apply_ros_environment(announce='x')
    drawn = os.environ['ROS_DOMAIN_ID']
    assert capsys.readouterr().out.startswith(f'x: ROS 2 domain {drawn} (drawn at random')
    monkeypatch.setenv('RMW_IMPLEMENTATION', 'rmw_cyclonedds_cpp')
    monkeypatch.setenv('FASTRTPS_DEFAULT_PROFILES_FILE', '/etc/my_profile.xml')
    monkeypatch.setenv('ROS_DOMAIN_ID', '42')
    for joining in (True, False):
        env = ros_environment(choose_domain=not joining)
        assert (env['RMW_IMPLEMENTATION'], env['FASTRTPS_DEFAULT_PROFILES_FILE'],
                env['ROS_DOMAIN_ID']) == ('rmw_cyclonedds_cpp', '/etc/my_profile.xml', '42')
    monkeypatch.setenv('ROS_DOMAIN_ID', 'five')
    with pytest.raises(ConfigError, match="ROS_DOMAIN_ID='five' is invalid"):
        ros_environment()


@pytest.mark.parametrize('launch_file', ['fly.launch.py', 'train.launch.py'])
def test_launch_files_set_the_discovery_settings_and_end_with_their_driver(launch_file):
    text = (share_dir() / 'launch' / launch_file).read_text()
    assert "SetEnvironmentVariable('ROS_AUTOMATIC_DISCOVERY_RANGE'" in text
    assert "'LOCALHOST'" in text
    # The profile that ros_environment() gives everything quad-rl starts, kept if set.
    assert "SetEnvironmentVariable('FASTRTPS_DEFAULT_PROFILES_FILE'" in text
    assert "'fastdds_localhost.xml'" in text and (share_dir() / 'config' /
                                                  'fastdds_localhost.xml').is_file()
    assert text.count('on_exit=Shutdown(') == 1


TASK = HoverTaskConfig(episode_s=1.5)
STEPS, SEEDS = 120, {'a': 1, 'b': 2}


def _action(k: int) -> np.ndarray:
    # A climb-and-sink with a little differential thrust, as test_lockstep_env flies.
    return 0.3 * np.sin(0.2 * k) + 0.01 * np.sin(0.3 * k + np.arange(4))


def _rollout_rows(env, seed: int, steps: int) -> list[np.ndarray]:
    obs, _ = env.reset(seed=seed)
    rows = [obs.astype(float)]
    for k in range(steps):
        obs, reward, terminated, truncated, _ = env.step(_action(k))
        rows.append(np.concatenate([obs, [reward, terminated, truncated]]))
        if terminated or truncated:
            obs, _ = env.reset()
            rows.append(obs.astype(float))
    return rows


def run_two_graphs(domains: dict[str, int], namespace: str, steps: int, log_dir: Path):
    """Two simulator/reward process pairs under the same names in the same namespace, graph
    'a' on ``domains['a']`` and 'b' on ``domains['b']``, driven step for step in turn. Returns
    (the environment of each node process started, what each graph's observer listed every
    10 steps, each graph's rows or the error that stopped it)."""
    import rclpy
    from rclpy.node import Node

    from quad_rl.ros.lockstep_env import LockstepHoverEnv

    before = set(children_of(os.getpid()))
    contexts, observers, envs, listings = {}, {}, {}, {'a': [], 'b': []}
    rows: dict[str, list | Exception] = {}
    try:
        for g, domain in domains.items():
            contexts[g] = rclpy.Context()
            rclpy.init(context=contexts[g], domain_id=domain)
            observers[g] = Node(f'observer_{g}', context=contexts[g])
            envs[g] = LockstepHoverEnv(TASK, mode='processes', namespace=namespace,
                                       context=contexts[g], log_dir=log_dir / g)
        started = {pid: environ_of(pid) for pid in set(children_of(os.getpid())) - before}
        for g in 'ab':
            rows[g] = [envs[g].reset(seed=SEEDS[g])[0].astype(float)]
        for k in range(steps):
            for g in 'ab':  # in turn: both graphs are mid-episode at every moment
                if isinstance(rows[g], Exception):
                    continue
                try:
                    o, reward, terminated, truncated, _ = envs[g].step(_action(k))
                    rows[g].append(np.concatenate([o, [reward, terminated, truncated]]))
                    if terminated or truncated:
                        rows[g].append(envs[g].reset()[0].astype(float))
                except (TimeoutError, RuntimeError) as exc:  # NodeLost is one
                    rows[g] = exc
            if k % 10 == 0:
                for g in 'ab':
                    listings[g].append(observers[g].get_node_names_and_namespaces())
    finally:
        for g in envs:
            envs[g].close()
        for g in contexts:
            observers[g].destroy_node()
            rclpy.try_shutdown(context=contexts[g])
    return started, listings, rows


def crossings(domains: dict[str, int], namespace: str, steps: int, started, listings,
              rows) -> list[str]:
    """Each isolation check that fails, in a line: empty when the graphs never met."""
    from quad_rl.sim.hover_env import HoverEnv
    failed = []
    # Every node process started: localhost discovery and its graph's own domain.
    by_domain = sorted(env['ROS_DOMAIN_ID'] for env in started.values())
    if by_domain != sorted([str(domains['a'])] * 2 + [str(domains['b'])] * 2):
        failed.append(f'node processes in domains {by_domain}, not 2 in each of {domains}')
    if any(env['ROS_AUTOMATIC_DISCOVERY_RANGE'] != 'LOCALHOST' for env in started.values()):
        failed.append('a node process discovers beyond localhost')
    # Each observer lists its own graph, once, and never a node of the other domain.
    own = [('simulator', namespace), ('reward', namespace), ('learner', namespace)]
    for g, other in (('a', 'b'), ('b', 'a')):
        if any((f'observer_{other}', '/') in names for names in listings[g]):
            failed.append(f'observer {g} lists observer {other}')
        if any(names.count(node) > 1 for names in listings[g] for node in own):
            failed.append(f'observer {g} lists a node of its graph twice')
        if not listings[g] or not all(node in listings[g][-1] for node in own):
            failed.append(f'observer {g} does not list its own graph')
    # Each graph gave exactly its own seed's rollout (the in-process twin, to 1e-9).
    for g in 'ab':
        if isinstance(rows[g], Exception):
            failed.append(f'graph {g} failed: {rows[g]!r}')
            continue
        twin = _rollout_rows(HoverEnv(TASK), SEEDS[g], steps)
        if len(rows[g]) != len(twin) or max(np.max(np.abs(a - b))
                                            for a, b in zip(rows[g], twin)) > 1e-9:
            failed.append(f'graph {g} is not its own seed\'s rollout')
    return failed


@pytest.mark.slow
def test_two_graphs_in_two_domains_run_side_by_side_and_never_meet(ros_env, ros_namespace,
                                                                   tmp_path):
    """Each graph returns exactly its own seed's rollout, and neither observer sees the other
    domain; the seeds start apart, so a graph that returned the other's would fail."""
    second = lease_domain()
    try:
        domains = {'a': int(ros_env['ROS_DOMAIN_ID']), 'b': second.domain}
        result = run_two_graphs(domains, ros_namespace, STEPS, tmp_path)
    finally:
        second.release()
    assert crossings(domains, ros_namespace, STEPS, *result) == []
    rows = result[2]
    assert np.max(np.abs(rows['a'][0] - rows['b'][0])) > 1e-3


@pytest.mark.slow
def test_with_both_graphs_in_one_domain_the_same_checks_fail(ros_env, ros_namespace, tmp_path):
    """The negative control: the isolation checks can fail. In one domain the two graphs'
    nodes meet, so the observers list each other and the rollouts mix."""
    domain = int(ros_env['ROS_DOMAIN_ID'])
    domains = {'a': domain, 'b': domain}
    failed = crossings(domains, ros_namespace, STEPS, *run_two_graphs(
        domains, ros_namespace, STEPS, tmp_path))
    print('\nin one domain: ' + '; '.join(failed))
    assert 'observer a lists observer b' in failed and 'observer b lists observer a' in failed
    assert any(line.startswith('graph ') for line in failed), failed
