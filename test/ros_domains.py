"""A ROS domain of a test's own on this host: a random draw alone lets two tests (of this or
another pytest process) share one, and then two graphs that cannot choose their namespace
(a training run's /quad_0) cross."""

from __future__ import annotations

from quad_rl.processes import RANDOM_DOMAINS, DomainLease


def lease_domain() -> DomainLease:
    """A domain in 1..101 that no other test holds until it is released."""
    lease = DomainLease.take(RANDOM_DOMAINS)
    assert lease is not None, f'every ROS domain in {RANDOM_DOMAINS} is held on this host'
    return lease
