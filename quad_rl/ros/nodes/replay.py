"""replay: publish a bag's messages back onto their topics in bag-time order, with /clock
made from bag time, like ``ros2 bag play --clock`` (``ros2 run quad_rl replay <bag>`` and
``quad-rl replay <bag>``)."""

from __future__ import annotations

import argparse
import signal
import sys
import threading
import time

from quad_rl.bags.index import select_episodes
from quad_rl.bags.reader import Bag
from quad_rl.bags.topics import BagError
from quad_rl.config import ConfigError


def build_parser(prog: str = 'replay') -> argparse.ArgumentParser:
    parser = argparse.ArgumentParser(prog=prog, description=__doc__)
    parser.add_argument('bag', help='bag folder (or its .mcap file)')
    parser.add_argument('--rate', type=float, default=1.0,
                        help='bag seconds per wall second (default 1: sim time in real time)')
    parser.add_argument('--max-speed', action='store_true',
                        help='publish as fast as possible (ignore --rate)')
    parser.add_argument('--episode', type=int, help='replay only this episode (default all)')
    parser.add_argument('--namespace', help='with --episode: only this graph\'s episode')
    parser.add_argument('--topics', nargs='+', help='only these bag topics')
    parser.add_argument('--remap', action='append', default=[], metavar='FROM:=TO',
                        help='publish bag topic FROM on TO (repeatable)')
    parser.add_argument('--no-clock', action='store_true', help='do not publish /clock')
    parser.add_argument('--wait-s', type=float, default=2.0,
                        help='wait up to this long for every topic to have a subscriber')
    return parser


def parse_remaps(remaps: list[str]) -> dict[str, str]:
    out = {}
    for text in remaps:
        src, sep, dst = text.partition(':=')
        if not sep or not src or not dst:
            raise ConfigError(f'--remap {text!r} is invalid: expected FROM:=TO')
        out['/' + src.lstrip('/')] = dst if dst.startswith('/') else '/' + dst
    return out


def replay_windows(bag: Bag, episode: int | None, namespace: str | None):
    """[(namespace or None, start_ns, stop_ns)]: which stretch of bag time to replay, and
    whose topics (a fleet's vehicle's are its fleet's: every vehicle of the fleet over
    that stretch)."""
    if episode is None:
        return [(None, None, None)]
    entries = select_episodes(bag.episodes(), episode, namespace)
    later = {e['namespace']: [x['start_ns'] for x in bag.episodes()
                              if x['namespace'] == e['namespace']] for e in entries}
    out = []
    for e in entries:
        after = [t for t in later[e['namespace']] if t > e['start_ns']]
        out.append((e.get('fleet', e['namespace']), e['start_ns'], min(after) if after else None))
    return out


def replay(args, node) -> int:
    from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
    from rosgraph_msgs.msg import Clock

    from quad_rl.ros.nodes.recorder import message_class
    log = node.get_logger()
    if args.rate <= 0:
        raise ConfigError(f'--rate {args.rate} is invalid: expected a value > 0')
    remaps = parse_remaps(args.remap)
    with Bag(args.bag) as bag:
        if bag.repaired:
            log.warning(f'{bag.path} was not closed (recorder killed?): reindexed, '
                        f'{bag.repaired} messages up to the last complete chunk')
        windows = replay_windows(bag, args.episode, args.namespace)
        conns = [c for c in bag.connections if (args.topics is None or c.topic in args.topics)
                 and not (c.topic == '/clock' and not args.no_clock)]
        if args.topics:
            missing = set(args.topics) - {c.topic for c in bag.connections}
            if missing:
                raise BagError(f'topics {sorted(missing)} are not in the bag (it has '
                               f'{sorted(bag.topics)})')
        publishers = {}
        for c in conns:
            latched = any(q.durability.name == 'TRANSIENT_LOCAL'
                          for q in c.ext.offered_qos_profiles)
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST,
                             depth=max(100, min(c.msgcount, 10000)),
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL if latched
                             else DurabilityPolicy.VOLATILE)
            publishers[c.topic] = node.create_publisher(message_class(c.msgtype),
                                                        remaps.get(c.topic, c.topic), qos)
        clock_pub = None if args.no_clock else node.create_publisher(
            Clock, remaps.get('/clock', '/clock'), QoSProfile(depth=100))
        deadline = time.monotonic() + args.wait_s
        while (time.monotonic() < deadline
               and not all(p.get_subscription_count() for p in publishers.values())):
            time.sleep(0.01)
        what = 'all episodes' if args.episode is None else f'episode {args.episode}'
        log.info(f'replaying {what} of {bag.path} ({len(publishers)} topics) '
                 + ('at max speed' if args.max_speed else f'at rate {args.rate:g}'))
        clock, sent, last = Clock(), 0, None
        t0_bag = t0_wall = None
        for ns, start, stop in windows:
            for topic, _, stamp, data in bag.messages(list(publishers), start, stop):
                if ns is not None and not topic.startswith(ns + '/'):
                    continue
                if not args.max_speed:
                    if t0_bag is None:
                        t0_bag, t0_wall = stamp, time.monotonic()
                    delay = t0_wall + (stamp - t0_bag) * 1e-9 / args.rate - time.monotonic()
                    if delay > 0:
                        time.sleep(delay)
                if clock_pub is not None and stamp != last:
                    clock.clock.sec, clock.clock.nanosec = divmod(stamp, 1_000_000_000)
                    clock_pub.publish(clock)
                    last = stamp
                publishers[topic].publish(bytes(data))
                sent += 1
        from rclpy.duration import Duration
        for pub in publishers.values():  # reliable delivery before the publishers go
            pub.wait_for_all_acked(Duration(seconds=5.0))
        log.info(f'replayed {sent} messages')
    return 0


def main(argv=None, prog: str = 'replay') -> int:
    argv = list(sys.argv if argv is None else ['replay', *argv])
    ours = argv
    if '--ros-args' in argv:  # rclpy only then: --help must not wait for it
        from rclpy.utilities import remove_ros_args
        ours = remove_ros_args(argv)
    args = build_parser(prog).parse_args(ours[1:])
    import rclpy
    from rclpy.executors import ExternalShutdownException, SingleThreadedExecutor
    from rclpy.node import Node

    from rclpy.signals import SignalHandlerOptions

    from quad_rl.ros.runtime import interrupted
    # Ctrl-C and SIGTERM raise KeyboardInterrupt in this thread, which then shuts the spinner
    # and the context down in order: rclpy's own handler shut the context down at once under
    # the spinner thread, and an interrupt 0.05 s into the replay once ended it in a
    # segmentation fault (under load, test_bags.py).
    rclpy.init(args=argv, signal_handler_options=SignalHandlerOptions.NO)
    signal.signal(signal.SIGINT, signal.default_int_handler)
    signal.signal(signal.SIGTERM, signal.default_int_handler)
    node = executor = spinner = None
    status = 0
    try:
        # Inside the try: a Ctrl-C while the node is still being made (its parameter
        # services already answer) ends it as quietly as one later (seen under load).
        node = Node('replay')
        # Spun beside the replay, so that its parameter services (ros2 param get /replay
        # ...) answer while it publishes.
        executor = SingleThreadedExecutor()
        executor.add_node(node)

        def spin():
            try:
                executor.spin()
            except ExternalShutdownException:  # Ctrl-C: the main thread says so
                pass
        spinner = threading.Thread(target=spin, daemon=True)
        spinner.start()
        status = replay(args, node)
    except (BagError, ConfigError) as exc:
        node.get_logger().error(str(exc))
        status = 2
    except (KeyboardInterrupt, Exception) as exc:
        if not interrupted(exc):
            raise
        status = 130
    finally:
        if executor is not None:
            executor.shutdown()
        if spinner is not None:
            spinner.join(timeout=5.0)
        if node is not None:
            node.destroy_node()
        rclpy.try_shutdown()
    return status
