"""Shared fixtures: every ROS test runs in its own random domain, localhost only."""

from __future__ import annotations

import os
import random
import uuid

import pytest

from quad_rl.processes import ros_environment


@pytest.fixture
def ros_env(monkeypatch) -> dict[str, str]:
    """A fresh ROS_DOMAIN_ID in 1..101 with LOCALHOST discovery, set in this process (for
    rclpy contexts created by the test) and returned for child processes."""
    env = ros_environment(domain_id=random.SystemRandom().randint(1, 101))
    for key, value in env.items():
        monkeypatch.setenv(key, value)
    return dict(os.environ)


@pytest.fixture
def ros_namespace() -> str:
    """A namespace of its own, so even a run that drew the same domain id cannot cross."""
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
