"""How every node runs: the Jazzy-safe main loop on an EventsExecutor (the fast one, see
docs/design.md §6), with a one-line error and exit status 2 for a bad parameter."""

from __future__ import annotations

import signal
import sys
import time

import rclpy
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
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


def stop_on_signals():
    """Make SIGINT and SIGTERM only ask this process to stop, and return the predicate that
    says whether one did: the loop that spins the node looks at it between slices, so a
    callback in progress (a simulator publishing its state) finishes before the node and its
    context go. rclpy's own handler would shut the context down under that callback, which
    then fails in publish() and is logged as FATAL with a traceback. A second signal while
    stopping raises KeyboardInterrupt, for a node that would not stop."""
    asked: list[int] = []

    def handler(signum, frame) -> None:
        if asked:
            raise KeyboardInterrupt
        asked.append(signum)
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, handler)
    return lambda: bool(asked)


def run_node(factory, args=None, serve=None) -> int:
    """Make the node and spin it (``serve(node, stop)`` instead where given: it must return
    once ``stop()`` is true) until it is done or asked to stop by SIGINT or SIGTERM; a bad
    parameter is one error line and status 2. A signal at any point, even while the node is
    still being made (its ready line just written), ends it quietly with status 0."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    node, status = None, 0
    try:
        node = factory()
        warn_unmatched_sections(node, list(sys.argv if args is None else args))
        (serve or (lambda n, stop: spin([n], stop=stop)))(node, stop)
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

    def short() -> list[tuple[str, int, int]]:
        """(topic, matched, wanted) of each publisher still short of what it waits for."""
        out = []
        for pub in publishers:
            wanted = max(node.count_subscribers(pub.topic_name), at_least.get(pub, 0))
            if pub.get_subscription_count() < wanted:
                out.append((pub.topic_name, pub.get_subscription_count(), wanted))
        return out
    if wait_until(lambda: not short(), timeout_s):
        return True
    missing = short()
    if missing:  # a subscriber may have come in the last moment
        node.get_logger().warning(
            f'after {timeout_s:g} s ' + ', '.join(f'{topic} has {n} of {wanted} subscribers'
                                                  for topic, n, wanted in missing)
            + ' matched: going on without the others (what they miss of this episode is lost '
            'to them)')
    return not missing
