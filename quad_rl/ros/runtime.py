"""How every node runs: the Jazzy-safe main loop on an EventsExecutor (the fast one, see
docs/design.md §6), with a one-line error and exit status 2 for a bad parameter."""

from __future__ import annotations

import sys
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from quad_rl.config import ConfigError
from quad_rl.ros.params import warn_unmatched_sections

# How often spin() looks at the futures, stop() and the deadline, s.
SLICE_S = 0.05


def spin(nodes, context=None, timeout_s: float | None = None, stop=None) -> None:
    """Spin nodes on one EventsExecutor until Ctrl-C, shutdown, ``timeout_s``, ``stop()``
    returning true, or until every node that has a ``done`` future has completed it."""
    context = context or rclpy.get_default_context()
    executor = EventsExecutor(context=context)
    for node in nodes:
        executor.add_node(node)
    futures = [node.done for node in nodes if getattr(node, 'done', None) is not None]
    deadline = None if timeout_s is None else time.monotonic() + timeout_s
    try:
        # EventsExecutor waits forever (deaf to Ctrl-C) when given no timeout, so spin in
        # short slices and check the futures, the context and the deadline in between. The
        # slices are spin_once calls, not spin_until_future_complete: that leaks one Python
        # object per call (the done callback it adds to the future), and a node process
        # running for days would notice.
        while context.ok():
            now = time.monotonic()
            end = now + SLICE_S if deadline is None else min(now + SLICE_S, deadline)
            if (now >= end or (futures and all(f.done() for f in futures))
                    or (stop is not None and stop())):
                break
            while now < end and context.ok():
                executor.spin_once(timeout_sec=end - now)
                now = time.monotonic()
    finally:
        executor.shutdown()


def wall_timer(node, period_s: float, callback):
    """A timer on the steady clock: the nodes' timers wait for peers, flush files and resend
    answers, all in wall time, so ``use_sim_time:=true`` (rclpy's parameter on every node)
    must not stop them until /clock moves, nor tie them to it."""
    return node.create_timer(period_s, callback, clock=Clock(clock_type=ClockType.STEADY_TIME))


def wait_until(condition, timeout_s: float, poll_s: float = 0.005) -> bool:
    """Poll ``condition`` (a DDS matching count, say: it needs no executor) until it holds."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            return False
        time.sleep(poll_s)
    return True


def run_node(factory, args=None, serve=None) -> int:
    """Make the node and spin it (``serve(node)`` instead where given) until it is done or
    interrupted; a bad parameter is one error line and status 2. An interrupt at any point,
    even while the node is still being made (its ready line just written), ends it quietly."""
    rclpy.init(args=args)
    node, status = None, 0
    try:
        node = factory()
        warn_unmatched_sections(node, list(sys.argv if args is None else args))
        (serve or (lambda n: spin([n])))(node)
        status = getattr(node, 'exit_status', 0)
    except ConfigError as exc:
        rclpy.logging.get_logger('quad_rl').error(str(exc))
        status = 2
    except (KeyboardInterrupt, Exception) as exc:
        if not interrupted(exc):
            raise
    finally:
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status


def interrupted(exc: BaseException) -> bool:
    """Whether ``exc`` means Ctrl-C (or SIGTERM): rclpy's signal handler shuts the context
    down at once, so a call into rcl under way then fails (RCLError: context is invalid, or
    ExternalShutdownException) before Python raises KeyboardInterrupt."""
    return isinstance(exc, KeyboardInterrupt) or not rclpy.ok()


def wait_for_known_subscribers(node, publishers, timeout_s: float = 2.0,
                               at_least: dict | None = None) -> bool:
    """Wait until each publisher is matched with every subscription the graph already lists
    for its topic, and with at least ``at_least[publisher]`` subscriptions where given: called
    at an episode start, so an observer that joined before (a recorder, a monitor) gets the
    episode from its first message. The explicit count is for a peer known to listen: its
    side of discovery may finish (it sees us, and goes on) before ours, and what we publish
    meanwhile never reaches it."""
    at_least = at_least or {}

    def matched() -> bool:
        return all(pub.get_subscription_count() >= max(node.count_subscribers(pub.topic_name),
                                                       at_least.get(pub, 0))
                   for pub in publishers)
    return wait_until(matched, timeout_s)
