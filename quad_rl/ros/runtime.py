"""How every node runs: the Jazzy-safe main loop on an EventsExecutor (the fast one, see
docs/design.md §6), with a one-line error and exit status 2 for a bad parameter."""

from __future__ import annotations

import os
import signal
import sys
import threading
import time
from pathlib import Path

import rclpy
from rcl_interfaces.msg import ParameterDescriptor
from rclpy.clock import Clock, ClockType
from rclpy.experimental import EventsExecutor
from rclpy.signals import SignalHandlerOptions
from quad_rl.config import ConfigError
from quad_rl.processes import PARENT_PID_ENV
from quad_rl.ros.params import warn_unmatched_sections

# How often spin() looks at the futures, stop() and the deadline, s.
SLICE_S = 0.05
COMPLAINT_PERIOD = 'complaint_period_s'
# How long a node asked to stop may take before it exits without cleaning up, s.
STOP_GRACE_S = 5.0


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


class Complaints:
    """A node's complaints about what it receives (a message rejected, stale or early), at
    most one log line per ``period_s``: a flood of bad messages (a rogue publisher at 10 kHz)
    costs one line a second, and the next line says how many were held back meanwhile.
    It logs like the node's logger (``error``, ``warning``); a steady-clock timer writes
    what is still held back once the flood stops. The period is the node's read-only
    ``complaint_period_s`` parameter (default 1 s)."""

    def __init__(self, node):
        self._logger = node.get_logger()
        if not node.has_parameter(COMPLAINT_PERIOD):
            node.declare_parameter(COMPLAINT_PERIOD, 1.0, ParameterDescriptor(
                description='At most one complaint about a received message per this many '
                            'seconds (0 = every one), with the count of those held back.',
                read_only=True))
        period = node.get_parameter(COMPLAINT_PERIOD).value
        if isinstance(period, bool) or not isinstance(period, (int, float)) or not period >= 0:
            raise ConfigError(f'{node.get_name()}.{COMPLAINT_PERIOD}={period!r} is invalid: '
                              'expected a number of seconds >= 0')
        self._period_s = float(period)
        self._last = -float('inf')  # monotonic time of the last line
        self._held = 0
        self._held_level = 'warning'
        self._lock = threading.Lock()  # a link's callbacks and its timer may share a node
        if self._period_s > 0:
            wall_timer(node, self._period_s, self.flush)

    def error(self, text: str) -> None:
        self._complain('error', text)

    def warning(self, text: str) -> None:
        self._complain('warning', text)

    def _complain(self, level: str, text: str) -> None:
        with self._lock:
            now = time.monotonic()
            if now - self._last < self._period_s:
                self._held += 1
                if level == 'error':
                    self._held_level = 'error'
                return
            self._write(level, text + self._held_note(now))

    def flush(self) -> None:
        """Write the count of what is held back, once its period has passed."""
        with self._lock:
            now = time.monotonic()
            if self._held and now - self._last >= self._period_s:
                n, level = self._held, self._held_level
                self._write(level, f'{n} complaint(s) held back in the '
                            f'{now - self._last:.1f} s since the last line')

    def _held_note(self, now: float) -> str:
        return (f' ({self._held} more complaint(s) held back in the {now - self._last:.1f} s '
                'before this one)') if self._held else ''

    def _write(self, level: str, text: str) -> None:
        self._held, self._held_level = 0, 'warning'
        # Two call sites: rclpy refuses a second severity from one.
        if level == 'error':
            self._logger.error(text)
        else:
            self._logger.warning(text)
        self._last = time.monotonic()  # after the line's own stamp (a first call is slow)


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


def watch_stop(stop, what: str) -> None:
    """A daemon thread that makes a node end however its main thread is held up: it asks the
    node to stop (SIGTERM, as Ctrl-C would) once the launcher named by ``QUAD_RL_PARENT_PID``
    is gone, and exits the process (status 1, one line) when the node is still running
    ``STOP_GRACE_S`` after it was asked. The kernel's parent-death signal (set by the launcher)
    is the first line of defence; this one also holds when that signal came before the node
    could act on it, or a callback never returned."""
    parent = os.environ.get(PARENT_PID_ENV, '')
    parent_pid = int(parent) if parent.isdigit() else None

    def watch() -> None:
        asked_at = orphaned_at = None
        while True:
            time.sleep(0.2)
            now = time.monotonic()
            if asked_at is not None:
                if now - asked_at > STOP_GRACE_S:
                    sys.stderr.write(f'[quad_rl] {what}: still running {STOP_GRACE_S:g} s '
                                     'after it was asked to stop: exiting without cleanup\n')
                    sys.stderr.flush()
                    os._exit(1)
            elif stop():
                asked_at = now
            elif parent_pid is not None and os.getppid() != parent_pid:
                if orphaned_at is None:  # the parent-death signal may be on its way
                    orphaned_at = now
                elif now - orphaned_at >= 0.5:
                    asked_at = now
                    os.kill(os.getpid(), signal.SIGTERM)
    threading.Thread(target=watch, name='stop-watch', daemon=True).start()


def one_torch_thread(node):
    """``node``, after setting one torch thread in its process if it has imported torch (an
    attention reward): one process per node and tensors of 5 tokens, so a thread team only
    adds latency. For a node's own process only (its main), never a learner's that composes
    it. A node that needs no torch never imports it (seconds of start-up)."""
    torch = sys.modules.get('torch')
    if torch is not None:
        torch.set_num_threads(1)
    return node


def run_node(factory, args=None, serve=None) -> int:
    """Make the node and spin it (``serve(node, stop)`` instead where given: it must return
    once ``stop()`` is true) until it is done or asked to stop by SIGINT or SIGTERM; a bad
    parameter is one error line and status 2. A signal at any point, even while the node is
    still being made (its ready line just written), ends it quietly with status 0."""
    rclpy.init(args=args, signal_handler_options=SignalHandlerOptions.NO)
    stop = stop_on_signals()
    watch_stop(stop, Path(sys.argv[0]).name)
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
