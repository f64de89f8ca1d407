"""Shared fixtures: every ROS test runs in its own random domain, localhost only."""

from __future__ import annotations

import os
import random
import uuid

import pytest

from quad_rl.graph import ros_environment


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
