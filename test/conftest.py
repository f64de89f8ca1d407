"""Shared fixtures: every ROS test runs in a domain of its own on this host, localhost only."""

from __future__ import annotations

import os
import uuid

import pytest

from namespace_hosts import namespace_hosts
from quad_rl.processes import ros_environment
from ros_domains import lease_domain


# Module- or class-scoped fixtures that cost seconds to make: a tiny search, a trained
# policy, a node set in processes, written bags. A worker makes its own copy of each it
# needs, so the tests that share one run on one worker.
SHARED_FIXTURES = {'searched', 'ppo_run', 'graph', 'shared_node', 'bags', 'dryden_series',
                   'trajectories'}


@pytest.hookimpl(tryfirst=True)  # before xdist's, which reads the groups
def pytest_collection_modifyitems(items):
    """Under pytest-xdist (tools/test.sh runs two workers) the tests of namespace hosts run on
    one worker, one after another: each makes a bridge and three hosts and may start a Ray
    cluster; so do the tests of a module that share one of its SHARED_FIXTURES. The rest
    hold their own ROS domain and need no grouping."""
    for item in items:
        names = set(getattr(item, 'fixturenames', ()))
        if 'hosts' in names:
            item.add_marker(pytest.mark.xdist_group('hosts'))
        elif names & SHARED_FIXTURES:
            item.add_marker(pytest.mark.xdist_group(item.module.__name__))


@pytest.fixture
def ros_env(monkeypatch):
    """A ROS_DOMAIN_ID of this test's own (lease_domain) with LOCALHOST discovery, set in this
    process (for rclpy contexts created by the test) and returned for child processes."""
    lease = lease_domain()
    monkeypatch.delenv('QUAD_RL_PEERS', raising=False)  # a shell's: the tests stay local
    for key, value in ros_environment(domain_id=lease.domain).items():
        monkeypatch.setenv(key, value)
    yield dict(os.environ)
    lease.release()


@pytest.fixture
def ros_namespace() -> str:
    """A namespace of its own, so that not even a graph outside the tests' domain leases (a
    user's, in the same domain) can cross; a test that cannot choose its namespace (a training
    run's /quad_0) relies on the lease alone."""
    return f'/t{uuid.uuid4().hex[:12]}'


@pytest.fixture
def rclpy_context(ros_env):
    """An initialised rclpy context of its own, shut down after the test."""
    import rclpy
    context = rclpy.Context()
    rclpy.init(context=context)
    yield context
    rclpy.try_shutdown(context=context)


@pytest.fixture(scope='module')
def one_torch_thread():
    """One torch thread for a module, as the reward node's main() sets: the tensors are tiny,
    and on a busy 2-core machine an OpenMP team per softmax made them ~10x slower. Results do
    not depend on it; the old value is restored for the other modules."""
    import torch
    previous = torch.get_num_threads()
    torch.set_num_threads(1)
    yield
    torch.set_num_threads(previous)


@pytest.fixture(scope='module')
def domain():
    """(environment, rclpy context) of a ROS domain of this module's own, localhost only, for
    its node processes (as ros_env, which is per test: these outlive one test)."""
    import rclpy
    lease = lease_domain()
    with pytest.MonkeyPatch.context() as mp:
        for key, value in ros_environment(domain_id=lease.domain).items():
            mp.setenv(key, value)
        context = rclpy.Context()
        rclpy.init(context=context)
        yield dict(os.environ, RCUTILS_LOGGING_BUFFERED_STREAM='0'), context
        rclpy.try_shutdown(context=context)
    lease.release()


@pytest.fixture
def hosts():
    """Three hosts on a bridge (network namespaces, test/namespace_hosts.py): skipped with a
    one-line reason where the kernel refuses them; deleted, with whatever runs in them, when
    the test ends, failed or not."""
    with namespace_hosts(3) as made:
        yield made
