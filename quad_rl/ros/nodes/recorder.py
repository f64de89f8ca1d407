"""recorder node: the loop topics of one or more namespaced graphs, as received (raw CDR), into
one rosbag2 folder (MCAP) per run, with the episode index; see quad_rl.bags for the format.

Bag time is sim time: the message's ``header.stamp``, or for the unstamped String topics the
newest stamp seen in that namespace (``episode``: the episode's start stamp, or for an
end record its last state's). The bag is
finalized on SIGINT/SIGTERM; chunks are flushed every ``flush_period_s`` and every
``chunk_kb``, so after ``kill -9`` everything up to the last flushed chunk reads back (the
reader reindexes the folder, as ``ros2 bag reindex`` does)."""

from __future__ import annotations

import dataclasses
import importlib
import json
import sys
import time
from pathlib import Path

import rclpy.logging
from rclpy.node import Node
from rclpy.qos import DurabilityPolicy, HistoryPolicy, QoSProfile, ReliabilityPolicy
from rclpy.task import Future
from std_msgs.msg import String

from quad_rl.bags.topics import (FLEET_TOPICS, LATCHED_TOPICS, LOOP_TOPICS, OTHER_TOPICS,
                                 STAMPED_TYPES,
                                 BagError, default_bag_name, episode_record_stamp_ns,
                                 header_stamp_ns, string_data)
from quad_rl.bags.index import describe_missed
from quad_rl.bags.writer import BagWriter
from quad_rl.config import ConfigError, field, require
from quad_rl.ros.params import ConfigNode, declare_config, reject_unknown_parameters
from quad_rl.ros.protocol import LATCHED_QOS, RECORDER_MATCHED
from quad_rl.ros.runtime import run_node, wall_timer


@dataclasses.dataclass
class RecorderConfig:
    """Parameters of the recorder node (fixed at start)."""

    namespaces: list = field([''], 'Namespaces of the graphs to record (\'\' = the root).')
    topics: list = field(list(LOOP_TOPICS), 'Topics, relative to each namespace (absolute '
                         'ones such as /clock once); a topic of another type as '
                         '\'name=pkg/msg/Type\'. A fleet\'s: fleet/state, fleet/rotor_cmd, '
                         'fleet/reward, fleet/reward/description, fleet/disturbance, '
                         'fleet/episode.')
    out_dir: str = field('bags', 'Folder that receives the bag folder.')
    name: str = field('', 'Bag folder name (empty = rosbag2_<date>-<time>).')
    compression: str = field('zstd', 'MCAP chunk compression: none or zstd.')
    split_size_mb: float = field(0.0, low=0.0,
                                 doc='Start a new .mcap file past this size, MB (0 = never).')
    split_duration_s: float = field(0.0, low=0.0,
                                    doc='Start a new .mcap file after this much bag (sim) '
                                        'time, s (0 = never).')
    chunk_kb: int = field(256, low=1,
                          doc='Close and flush an MCAP chunk at this size, KiB.')
    flush_period_s: float = field(1.0, 'Close and flush the open chunk this often (wall '
                                  'time), s: the most a kill -9 loses.')
    qos_depth: int = field(1000, low=1,
                           doc='Subscription history depth, so a burst is not overwritten '
                               'before it is written.')

    def validate(self) -> None:
        require(all(isinstance(n, str) for n in self.namespaces) and self.namespaces,
                'namespaces', self.namespaces, 'a non-empty list of namespaces')
        require(all(isinstance(t, str) and t for t in self.topics) and self.topics, 'topics',
                self.topics, 'a non-empty list of topic names')
        require(self.compression in ('none', 'zstd'), 'compression', self.compression,
                'none or zstd')
        require(self.split_size_mb >= 0, 'split_size_mb', self.split_size_mb, 'a value >= 0')
        require(self.split_duration_s >= 0, 'split_duration_s', self.split_duration_s,
                'a value >= 0')
        require(self.chunk_kb > 0, 'chunk_kb', self.chunk_kb, 'an integer > 0')
        require(self.flush_period_s > 0, 'flush_period_s', self.flush_period_s, 'a value > 0')
        require(self.qos_depth > 0, 'qos_depth', self.qos_depth, 'an integer > 0')


def message_class(msgtype: str):
    """The rclpy class of 'pkg/msg/Type', or a one-line ConfigError."""
    pkg, _, name = msgtype.rpartition('/')
    try:
        return getattr(importlib.import_module(pkg.replace('/', '.')), name)
    except (ImportError, AttributeError, ValueError):
        raise ConfigError(f'message type {msgtype!r} is not installed') from None


def offered_qos(node: Node, topic: str) -> list:
    """The QoS its publishers offer, as rosbags Qos (what ros2 bag stores in metadata)."""
    from rosbags.interfaces import (Qos, QosDurability, QosHistory, QosLiveliness,
                                    QosReliability, QosTime)

    def t(duration) -> QosTime:
        return QosTime(*divmod(duration.nanoseconds, 1_000_000_000))
    out = []
    if not node.context.ok():  # after SIGINT the graph cannot be asked any more
        return out
    for info in node.get_publishers_info_by_topic(topic):
        q = info.qos_profile
        out.append(Qos(QosHistory(int(q.history)), q.depth, QosReliability(int(q.reliability)),
                       QosDurability(int(q.durability)), t(q.deadline), t(q.lifespan),
                       QosLiveliness(int(q.liveliness)), t(q.liveliness_lease_duration),
                       q.avoid_ros_namespace_conventions))
    return out


def resolve_topics(cfg: RecorderConfig) -> list[tuple[str, str, str]]:
    """(namespace, full topic name, type) of every recorded topic."""
    known = {**LOOP_TOPICS, **FLEET_TOPICS, **OTHER_TOPICS}
    out, seen = [], set()
    for entry in cfg.topics:
        topic, _, msgtype = entry.partition('=')
        msgtype = msgtype or known.get(topic)
        if not msgtype:
            raise ConfigError(f'topics entry {entry!r} is invalid: its type is unknown; give '
                              f'it as {topic}=pkg/msg/Type or use one of '
                              f'{", ".join(known)}')
        for ns in ([''] if topic.startswith('/') else cfg.namespaces):
            ns = ns.strip('/')
            name = topic if topic.startswith('/') else f'/{ns}/{topic}'.replace('//', '/')
            if name not in seen:
                seen.add(name)
                out.append((f'/{ns}' if ns else '', name, msgtype))
    return out


class RecorderNode(ConfigNode):
    """Subscribes raw to every configured topic and writes what arrives to one bag."""

    def __init__(self, **kwargs):
        super().__init__('recorder', **kwargs)
        self.cfg = declare_config(self, RecorderConfig, read_only=True)
        reject_unknown_parameters(self)
        topics = resolve_topics(self.cfg)
        self._last_stamp: dict[str, int] = {}
        self._subs = []
        for ns, name, msgtype in topics:
            cls = message_class(msgtype)
            rel = name[len(ns) + 1:]
            qos = QoSProfile(history=HistoryPolicy.KEEP_LAST, depth=self.cfg.qos_depth,
                             reliability=ReliabilityPolicy.RELIABLE,
                             durability=DurabilityPolicy.TRANSIENT_LOCAL
                             if rel in LATCHED_TOPICS else DurabilityPolicy.VOLATILE)
            self._subs.append(self.create_subscription(
                cls, name, self._guarded(
                    lambda data, a=(ns, rel, name, msgtype): self._on_message(a, data)),
                qos, raw=True))
        self.path = Path(self.cfg.out_dir) / (self.cfg.name or default_bag_name())
        try:
            self.writer = BagWriter(
                self.path, self.cfg.compression,
                split_size_bytes=int(self.cfg.split_size_mb * 1e6),
                split_duration_ns=int(self.cfg.split_duration_s * 1e9),
                chunk_bytes=self.cfg.chunk_kb * 1024,
                custom_data={'quad_rl.namespaces': ','.join(self.cfg.namespaces)})
        except (BagError, OSError) as exc:
            raise ConfigError(f'cannot record to {self.path}: {exc}') from None
        self._pending: dict[str, tuple[str, float, list]] = {}
        # Done (spinning ends) when the bag can no longer be written: status 1.
        self.done = Future()
        self.exit_status = 0
        wall_timer(self, min(self.cfg.flush_period_s, 0.1), self._guarded(self._add_pending))
        wall_timer(self, self.cfg.flush_period_s, self._guarded(self._flush))
        # Who is recorded, latched: a graph can wait for the recorder before it starts, since a
        # recorder that matches a publisher late misses what came before (as ros2 bag does).
        self._matched_pub = self.create_publisher(String, RECORDER_MATCHED, LATCHED_QOS)
        self._matched: dict[str, int] | None = None
        wall_timer(self, 0.05, self._publish_matched)
        self.get_logger().info(f'recording {len(topics)} topics of namespaces '
                               f'{self.cfg.namespaces} to {self.path}')

    def _guarded(self, write):
        """``write`` (a callback that writes to the bag), ending the recording with one error
        line, not a traceback, where the bag's disk is full or gone (OSError): what was
        written before stays readable (quad-rl info reindexes it), and the node ends with
        status 1, so the run that started it stops and names the bag."""
        def guarded(*args) -> None:
            if self.writer is None or self.done.done():
                return
            try:
                write(*args)
            except OSError as exc:
                self._fail(exc)
        return guarded

    def _fail(self, exc: OSError) -> None:
        written = sum(self.writer.counts.values())
        self.get_logger().error(
            f'recording stopped: {exc.strerror or exc} writing {self.path} ({written} messages '
            'written before; quad-rl info reindexes and reads them once there is space)')
        self.writer.abandon()
        self.writer = None
        self.exit_status = 1
        self.done.set_result(1)

    def _publish_matched(self) -> None:
        counts = {sub.topic_name: sub.get_publisher_count() for sub in self._subs}
        if counts != self._matched:
            self._matched = counts
            self._matched_pub.publish(String(data=json.dumps(counts)))

    def _on_message(self, topic: tuple[str, str, str, str], data: bytes) -> None:
        ns, rel, name, msgtype = topic
        try:
            if msgtype in STAMPED_TYPES:
                stamp = header_stamp_ns(data)
                if stamp > self._last_stamp.get(ns, -1):
                    self._last_stamp[ns] = stamp
            elif rel in ('episode', 'fleet/episode'):
                stamp = episode_record_stamp_ns(json.loads(string_data(data)))
            else:
                stamp = self._last_stamp.get(ns, 0)
        except Exception as exc:  # a cut or foreign message: say so, keep recording
            self.get_logger().error(f'{name}: message not recorded ({exc})')
            return
        if name in self.writer.connections:
            self.writer.write(name, stamp, data)
            return
        # Data can arrive before the ROS graph cache lists its publisher: hold the topic's
        # messages (in order) until its offered QoS is known, or for at most 1 s.
        pending = self._pending.setdefault(name, (msgtype, time.monotonic(), []))
        pending[2].append((stamp, data))
        self._add_pending()

    def _add_pending(self, final: bool = False) -> None:
        for name, (msgtype, since, messages) in list(self._pending.items()):
            qos = offered_qos(self, name)
            if not qos and not final and time.monotonic() - since < 1.0:
                continue
            if not qos:
                self.get_logger().warning(f'{name}: publisher QoS unknown, not in the bag')
            del self._pending[name]
            self.writer.add_topic(name, msgtype, qos)
            for stamp, data in messages:
                self.writer.write(name, stamp, data)

    def _flush(self) -> None:
        self._add_pending()
        self.writer.flush()

    def destroy_node(self):
        if getattr(self, 'writer', None) is not None:
            writer = self.writer
            try:
                self._add_pending(final=True)
                self.writer = None
                writer.close()
            except OSError as exc:
                self.writer = None
                rclpy.logging.get_logger('recorder').error(
                    f'{writer.path} not finished: {exc.strerror or exc} (quad-rl info '
                    'reindexes it once there is space)')
                writer.abandon()
                return super().destroy_node()
            episodes = len(writer.episodes.entries())
            # The context may be gone (SIGINT): a plain logger still prints.
            log = rclpy.logging.get_logger('recorder')
            log.info(f'wrote {sum(writer.counts.values())} messages, {episodes} episode(s) to '
                     f'{writer.path}')
            for line in describe_missed(writer.episodes.missed()):
                log.warning(f'not in the bag: {line}')
        return super().destroy_node()


def main(args=None):
    sys.exit(run_node(RecorderNode, args))


def wait_for_recorder(topics, context, timeout_s: float = 20.0) -> None:
    """Block until the recorder reports a matched publisher on each of ``topics`` (fully
    qualified names), so a graph started next is recorded from its first message."""
    from quad_rl.ros.runtime import spin
    node = Node('recorder_waiter', context=context)
    want = set(topics)
    latest: dict[str, int] = {}

    def on_matched(msg: String) -> None:
        latest.clear()
        latest.update(json.loads(msg.data))

    def ready() -> bool:
        return all(latest.get(t, 0) > 0 for t in want)
    node.create_subscription(String, f'/{RECORDER_MATCHED}', on_matched, LATCHED_QOS)
    try:
        spin([node], context=context, timeout_s=timeout_s, stop=ready)
    finally:
        node.destroy_node()
    if not ready():
        missing = sorted(t for t in want if latest.get(t, 0) == 0)
        raise TimeoutError(f'the recorder matched no publisher on {", ".join(missing)} '
                           f'within {timeout_s} s')
