"""Bags of the loop topics: rosbag2 folders (metadata.yaml version 9 + MCAP, ros2msg schemas,
CDR) written from raw CDR bytes, their episode index, repair after a crash, and reading back.
ROS-free (rosbags only); the recorder node and the launcher that starts it are on the ROS side."""

from __future__ import annotations

import bisect
import fcntl
import json
import os
import struct
import time
from array import array
from functools import lru_cache
from io import BytesIO, StringIO
from pathlib import Path
from typing import Iterable, Iterator

LOOP_TOPICS = {
    'odom': 'nav_msgs/msg/Odometry',
    'rotor_speed': 'sensor_msgs/msg/JointState',
    'rotor_cmd': 'sensor_msgs/msg/JointState',
    'reward': 'sensor_msgs/msg/JointState',
    'reward/description': 'std_msgs/msg/String',
    'disturbance/wrench': 'geometry_msgs/msg/WrenchStamped',
    'disturbance/wind': 'geometry_msgs/msg/Vector3Stamped',
    'episode': 'std_msgs/msg/String',
}
"""Relative loop topic -> type: what the recorder records by default."""
OTHER_TOPICS = {'/clock': 'rosgraph_msgs/msg/Clock'}
"""Known topics that are not recorded by default (replay makes /clock from bag time)."""
STAMPED_TYPES = {t for t in LOOP_TOPICS.values() if t != 'std_msgs/msg/String'}
"""Types whose first field is a std_msgs/Header: their bag time is the header stamp."""
LATCHED_TOPICS = {'reward/description'}
EPISODES_KEY = 'quad_rl.episodes'
MCAP_MAGIC = b'\x89MCAP0\r\n'


class BagError(RuntimeError):
    """A bag that cannot be written or read; the message is one line."""


@lru_cache(maxsize=1)
def typestore():
    from rosbags.typesys import Stores, get_typestore
    return get_typestore(Stores.ROS2_JAZZY)


def split_topic(name: str) -> tuple[str, str]:
    """('/ns', 'odom') for '/ns/odom'; ('', name) for a topic that is not a loop topic."""
    for rel in sorted(LOOP_TOPICS, key=len, reverse=True):
        if name == f'/{rel}' or name.endswith(f'/{rel}'):
            return name[:-len(rel) - 1], rel
    return '', name


def header_stamp_ns(data) -> int:
    """The header.stamp of a CDR message whose first field is a std_msgs/Header."""
    fmt = '<iI' if data[1] & 1 else '>iI'
    sec, nanosec = struct.unpack_from(fmt, data, 4)
    return sec * 1_000_000_000 + nanosec


def string_data(data) -> str:
    return typestore().deserialize_cdr(bytes(data), 'std_msgs/msg/String').data


def episode_end_record(start_stamp_ns: int, end_stamp_ns: int, outcome: str,
                       reason: str = '', episode: int | None = None) -> str:
    """The JSON of an episode-end record on the ``episode`` topic (published by the learner
    when it ends an episode early, e.g. 'cut short' because a node went quiet): it names the
    episode by the stamp of its first state, so the index can find it."""
    return json.dumps({'episode': episode, 'start_stamp_ns': int(start_stamp_ns),
                       'end_stamp_ns': int(end_stamp_ns), 'outcome': outcome,
                       'reason': reason})


def episode_record_stamp_ns(info: dict) -> int:
    """The bag time of an ``episode`` record: its episode's start, or for an end record, the
    episode's last state."""
    return int(info.get('end_stamp_ns', info['start_stamp_ns']))


class EpisodeIndex:
    """Episodes of each namespace, from the simulator's ``episode`` messages, the ``odom``
    states and the ``rotor_cmd`` commands. Topics of one graph arrive in any order relative to
    each other, so states are assigned to episodes by stamp when the index is read. An
    end record (:func:`episode_end_record`) on ``episode`` sets its episode's outcome."""

    def __init__(self):
        self._starts: dict[str, list[dict]] = {}
        self._ends: dict[str, dict[int, dict]] = {}
        self._states: dict[str, array] = {}
        self._commands: dict[str, array] = {}

    def observe(self, topic: str, stamp_ns: int, data) -> None:
        ns, rel = split_topic(topic)
        if rel == 'episode':
            try:
                info = json.loads(string_data(data))
                if 'outcome' in info:
                    self._ends.setdefault(ns, {})[int(info['start_stamp_ns'])] = {
                        'outcome': str(info['outcome']), 'reason': str(info.get('reason', ''))}
                    return
                self._starts.setdefault(ns, []).append(
                    {'episode': int(info['episode']), 'seed': info.get('seed'),
                     'position_m': info.get('position_m'),
                     'start_ns': int(info['start_stamp_ns'])})
            except (ValueError, KeyError, TypeError):
                pass  # not ours: no index entry
        elif rel == 'odom':
            self._states.setdefault(ns, array('q')).append(stamp_ns)
        elif rel == 'rotor_cmd':
            self._commands.setdefault(ns, array('q')).append(stamp_ns)

    def entries(self) -> list[dict]:
        """One dict per episode: namespace, episode, seed, position_m (start), start_ns,
        end_ns (its last state), states, outcome. The outcome is what a bag can know: 'ended'
        when the episode's last state got no command (the learner ended it: terminated,
        truncated or done), 'cut short' when it did (the bag stopped while it ran on); an end
        record's outcome (and its reason, as ``reason``) wins over both."""
        out = []
        for ns, starts in sorted(self._starts.items()):
            starts = sorted(starts, key=lambda e: e['start_ns'])
            states = sorted(self._states.get(ns, ()))
            commands = set(self._commands.get(ns, ()))
            for i, e in enumerate(starts):
                stop = starts[i + 1]['start_ns'] if i + 1 < len(starts) else None
                lo = bisect.bisect_left(states, e['start_ns'])
                hi = len(states) if stop is None else bisect.bisect_left(states, stop)
                end = states[hi - 1] if hi > lo else e['start_ns']
                cut = stop is None and end in commands
                entry = {'namespace': ns, **e, 'end_ns': end, 'states': hi - lo,
                         'outcome': 'cut short' if cut else 'ended'}
                record = self._ends.get(ns, {}).get(e['start_ns'])
                if record is not None:
                    entry['outcome'] = record['outcome']
                    if record['reason']:
                        entry['reason'] = record['reason']
                out.append(entry)
        return out


def _qos_list(profiles):
    from rosbags.rosbag2.metadata import dump_qos_v9
    return dump_qos_v9(list(profiles))


def _qos_yaml(profiles) -> str:
    """The offered QoS as the YAML text that rosbag2 stores in MCAP channel metadata."""
    from ruamel.yaml import YAML
    yaml = YAML(typ='safe')
    yaml.default_flow_style = False
    text = StringIO()
    yaml.dump(_qos_list(profiles), text)
    return text.getvalue().strip()


class _McapFile:
    """One MCAP file of a bag: rosbags' MCAP writer, named ``<bag>_<i>.mcap`` as rosbag2 names
    it, with chunks closed and flushed on demand so a killed writer loses at most one."""

    def __init__(self, path: Path, compressed: bool, lock: bool = True):
        from rosbags.rosbag2.enums import CompressionMode
        from rosbags.rosbag2.storage_mcap import McapWriter
        # rosbags names the file after its folder: write in a scratch folder and move it.
        scratch = path.parent / f'.{path.stem}'
        scratch.mkdir()
        self.storage = McapWriter(scratch, CompressionMode.STORAGE if compressed
                                  else CompressionMode.NONE)
        os.replace(self.storage.path, path)
        scratch.rmdir()
        self.storage.path = path
        self.path = path
        if lock:  # readers repair only files that no live writer holds
            fcntl.flock(self.storage.bio.fileno(), fcntl.LOCK_EX | fcntl.LOCK_NB)
        self.start_ns = 2**63 - 1
        self.end_ns = 0
        self.count = 0
        self.topics: set[str] = set()
        self._types: set[str] = set()

    def add(self, connection) -> None:
        self.topics.add(connection.topic)
        if connection.msgtype not in self._types:
            self._types.add(connection.msgtype)
            self.storage.add_msgtype(connection)
        self.storage.add_connection(connection, _qos_yaml(connection.ext.offered_qos_profiles))

    def write(self, connection, stamp_ns: int, data) -> None:
        self.storage.write(connection, stamp_ns, data)
        self.start_ns = min(self.start_ns, stamp_ns)
        self.end_ns = max(self.end_ns, stamp_ns)
        self.count += 1

    def pending_bytes(self) -> int:
        return self.storage.chunk.bio.tell() if self.storage.chunk.msgs else 0

    def flush(self) -> None:
        if self.storage.chunk.msgs:
            self.storage.close_chunk()
        self.storage.bio.flush()

    def info(self) -> dict:
        start = self.start_ns if self.count else 0
        return {'path': self.path.name, 'starting_time': {'nanoseconds_since_epoch': start},
                'duration': {'nanoseconds': max(0, self.end_ns - start)},
                'message_count': self.count}

    def close(self, metadata: str) -> None:
        self.storage.close(9, metadata)


class BagWriter:
    """Writes one rosbag2 folder: ``<name>_<i>.mcap`` files (split by size or bag time) and
    ``metadata.yaml`` (version 9, episode index in ``custom_data``) on :meth:`close`. Messages
    are raw CDR bytes with their bag time (ns); topics are added on first use with their
    schema (the full concatenated ros2msg definition) and the publishers' offered QoS."""

    def __init__(self, path: Path, compression: str = 'zstd', split_size_bytes: int = 0,
                 split_duration_ns: int = 0, chunk_bytes: int = 256 * 1024,
                 custom_data: dict[str, str] | None = None):
        self.path = Path(path)
        if compression not in ('none', 'zstd'):
            raise BagError(f'compression={compression!r} is invalid: expected none or zstd')
        if self.path.exists():
            raise BagError(f'{self.path} exists already: a bag is never overwritten')
        self.path.mkdir(parents=True)
        self.compressed = compression == 'zstd'
        self.split_size_bytes = split_size_bytes
        self.split_duration_ns = split_duration_ns
        self.chunk_bytes = chunk_bytes
        self.custom_data = dict(custom_data or {})
        self.connections: dict[str, object] = {}
        self.counts: dict[str, int] = {}
        self.episodes = EpisodeIndex()
        self._done: list[dict] = []
        self._file = self._open_file()

    def _open_file(self) -> _McapFile:
        f = _McapFile(self.path / f'{self.path.name}_{len(self._done)}.mcap', self.compressed)
        for connection in self.connections.values():
            f.add(connection)
        return f

    @property
    def files(self) -> list[Path]:
        return [self.path / d['path'] for d in self._done] + [self._file.path]

    def add_topic(self, topic: str, msgtype: str, offered_qos: Iterable = ()) -> None:
        from rosbags.interfaces import (ConnectionExtRosbag2, MessageDefinition,
                                        MessageDefinitionFormat)
        from rosbags.interfaces import Connection
        store = typestore()
        if msgtype not in store.types:
            raise BagError(f'message type {msgtype!r} of {topic} is unknown to the typestore')
        msgdef, _ = store.generate_msgdef(msgtype, ros_version=2)
        connection = Connection(
            id=len(self.connections) + 1, topic=topic, msgtype=msgtype,
            msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
            digest=store.hash_rihs01(msgtype), msgcount=0,
            ext=ConnectionExtRosbag2(serialization_format='cdr',
                                     offered_qos_profiles=list(offered_qos)),
            owner=self)
        self.connections[topic] = connection
        self.counts[topic] = 0
        self._file.add(connection)

    def write(self, topic: str, stamp_ns: int, data) -> None:
        f = self._file
        if (self.split_duration_ns and f.count
                and stamp_ns - f.start_ns >= self.split_duration_ns):
            f = self._rotate()
        f.write(self.connections[topic], stamp_ns, data)
        self.counts[topic] += 1
        self.episodes.observe(topic, stamp_ns, data)
        if f.pending_bytes() >= self.chunk_bytes:
            self.flush()

    def flush(self) -> None:
        """Close the open chunk and hand it to the OS: a kill after this loses nothing."""
        self._file.flush()
        if self.split_size_bytes and self._file.storage.bio.tell() >= self.split_size_bytes:
            self._rotate()

    def _rotate(self) -> _McapFile:
        self._done.append(self._file.info())
        self._file.close(self._metadata_text(inner=True))
        self._file = self._open_file()
        return self._file

    def _metadata(self) -> dict:
        files = self._done + ([self._file.info()] if self._file is not None else [])
        counted = [d for d in files if d['message_count']]
        start = min((d['starting_time']['nanoseconds_since_epoch'] for d in counted), default=0)
        end = max((d['starting_time']['nanoseconds_since_epoch'] + d['duration']['nanoseconds']
                   for d in counted), default=0)
        custom = dict(self.custom_data)
        custom[EPISODES_KEY] = json.dumps(self.episodes.entries())
        return {'version': 9, 'storage_identifier': 'mcap',
                'relative_file_paths': [d['path'] for d in files],
                'duration': {'nanoseconds': end - start},
                'starting_time': {'nanoseconds_since_epoch': start},
                'message_count': sum(d['message_count'] for d in files),
                'topics_with_message_count': [
                    {'topic_metadata': {'name': c.topic, 'type': c.msgtype,
                                        'serialization_format': 'cdr',
                                        'offered_qos_profiles': _qos_list(
                                            c.ext.offered_qos_profiles),
                                        'type_description_hash': c.digest},
                     'message_count': self.counts[c.topic]}
                    for c in self.connections.values()],
                'compression_format': '', 'compression_mode': '',
                'files': files, 'custom_data': custom, 'ros_distro': 'jazzy'}

    def _metadata_text(self, inner: bool = False) -> str:
        from ruamel.yaml import YAML
        yaml = YAML(typ='safe')
        yaml.default_flow_style = False
        text = StringIO()
        info = self._metadata()
        yaml.dump(info if inner else {'rosbag2_bagfile_information': info}, text)
        return text.getvalue().strip() if inner else text.getvalue()

    def close(self) -> None:
        """Write the summary of the last file and metadata.yaml (atomically)."""
        if self._file is None:
            return
        self._file.close(self._metadata_text(inner=True))
        text = self._metadata_text()
        self._done.append(self._file.info())
        self._file = None
        tmp = self.path / '.metadata.yaml.tmp'
        tmp.write_text(text, 'utf8')
        os.replace(tmp, self.path / 'metadata.yaml')

    def __enter__(self) -> 'BagWriter':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


# -- repair ----------------------------------------------------------------------------

def _records(fh, size: int) -> Iterator[tuple[int, int, bytes | None]]:
    """(opcode, offset, body) of each complete record after the MCAP header; the body only
    for the records a repair needs (schema, channel, message, chunk)."""
    pos = 8
    while pos + 9 <= size:
        fh.seek(pos)
        head = fh.read(9)
        op, length = head[0], struct.unpack('<Q', head[1:])[0]
        if pos + 9 + length > size:
            return
        body = fh.read(length) if op in (0x03, 0x04, 0x05, 0x06) else None
        yield op, pos, body
        pos += 9 + length


def _read_str(buf: BytesIO) -> str:
    (n,) = struct.unpack('<I', buf.read(4))
    return buf.read(n).decode()


def _inner_records(op: int, body: bytes) -> Iterator[tuple[int, bytes]]:
    if op != 0x06:
        yield op, body
        return
    buf = BytesIO(body)
    buf.seek(28)
    compression = _read_str(buf)
    (size,) = struct.unpack('<Q', buf.read(8))
    data = buf.read(size)
    if compression == 'zstd':
        try:
            from compression import zstd
        except ImportError:
            from backports import zstd
        data = zstd.decompress(data)
    elif compression:
        raise BagError(f'chunk compression {compression!r} is not supported')
    pos = 0
    while pos + 9 <= len(data):
        iop, length = data[pos], struct.unpack_from('<Q', data, pos + 1)[0]
        yield iop, data[pos + 9:pos + 9 + length]
        pos += 9 + length


def reindex(folder: Path) -> int:
    """Make a bag whose writer died readable again, like ``ros2 bag reindex``: every message
    of each complete chunk (and unchunked record) is rewritten into an indexed MCAP file and
    metadata.yaml (with the episode index) is rebuilt. Returns the messages kept."""
    from rosbags.interfaces import (Connection, ConnectionExtRosbag2, MessageDefinition,
                                    MessageDefinitionFormat)
    from rosbags.rosbag2.storage_mcap import get_qos
    folder = Path(folder)
    files = sorted(folder.glob('*.mcap'), key=lambda p: (len(p.name), p.name))
    if not files:
        raise BagError(f'{folder} holds no metadata.yaml and no .mcap file: not a bag')
    writer = BagWriter.__new__(BagWriter)
    writer.path, writer.compressed, writer.custom_data = folder, True, {}
    writer.split_size_bytes = writer.split_duration_ns = 0
    writer.chunk_bytes = 1 << 20
    writer.connections, writer.counts, writer.episodes, writer._done = {}, {}, EpisodeIndex(), []
    kept = 0
    for path in files:
        with open(path, 'rb') as fh:
            try:
                fcntl.flock(fh.fileno(), fcntl.LOCK_SH | fcntl.LOCK_NB)
            except BlockingIOError:
                raise BagError(f'{path} is still being recorded: stop the recorder first') \
                    from None
            size = os.fstat(fh.fileno()).st_size
            if fh.read(8) != MCAP_MAGIC:
                raise BagError(f'{path} is not an MCAP file')
            tmp = path.with_name(f'.{path.name}.reindex')
            tmp.unlink(missing_ok=True)
            out = _McapFile(tmp, compressed=True, lock=False)
            writer._file = out
            schemas, channels = {}, {}
            for op, _, body in _records(fh, size):
                if body is None:
                    continue
                for iop, rec in _inner_records(op, body):
                    buf = BytesIO(rec)
                    if iop == 0x03:
                        sid = struct.unpack('<H', buf.read(2))[0]
                        name = _read_str(buf)
                        _read_str(buf)  # encoding: ros2msg
                        schemas[sid] = (name, _read_str(buf))
                    elif iop == 0x04:
                        cid, sid = struct.unpack('<HH', buf.read(4))
                        topic = _read_str(buf)
                        _read_str(buf)  # message encoding: cdr
                        (mlen,) = struct.unpack('<I', buf.read(4))
                        channels[cid] = (topic, sid, buf.read(mlen))
                    elif iop == 0x05:
                        cid, _seq, stamp = struct.unpack('<HIQ', buf.read(14))
                        data = rec[22:]
                        topic, sid, meta = channels[cid]
                        if topic not in writer.connections:
                            msgtype, msgdef = schemas[sid]
                            connection = Connection(
                                id=len(writer.connections) + 1, topic=topic, msgtype=msgtype,
                                msgdef=MessageDefinition(MessageDefinitionFormat.MSG, msgdef),
                                digest=typestore().hash_rihs01(msgtype), msgcount=0,
                                ext=ConnectionExtRosbag2('cdr', get_qos(meta)), owner=writer)
                            writer.connections[topic] = connection
                            writer.counts[topic] = 0
                        if topic not in out.topics:
                            out.add(writer.connections[topic])
                        out.write(writer.connections[topic], stamp, data)
                        writer.counts[topic] += 1
                        writer.episodes.observe(topic, stamp, data)
                        kept += 1
                        if out.pending_bytes() >= writer.chunk_bytes:
                            out.flush()
            writer._file = out
            out.close(writer._metadata_text(inner=True))
            writer._done.append(dict(out.info(), path=path.name))
        os.replace(tmp, path)
    writer._file = None
    (folder / 'metadata.yaml').write_text(writer._metadata_text(), 'utf8')
    return kept


# -- reading ---------------------------------------------------------------------------

class Bag:
    """A bag opened for reading with rosbags' AnyReader. A folder whose writer died (no
    metadata.yaml) is reindexed first. Every failure is a one-line :class:`BagError`."""

    def __init__(self, path: Path | str, repair: bool = True):
        from rosbags.highlevel import AnyReader
        path = Path(path)
        if not path.exists():
            raise BagError(f'{path} does not exist')
        folder = path if path.is_dir() else path.parent
        if path.is_file() and path.suffix != '.mcap' and path.name != 'metadata.yaml':
            raise BagError(f'{path} is not a bag: expected a rosbag2 folder or its .mcap file')
        self.path = folder
        self.repaired = 0
        if not (folder / 'metadata.yaml').exists():
            if not repair:
                raise BagError(f'{folder} has no metadata.yaml: the recorder did not finish')
            self.repaired = reindex(folder)
        try:
            self.reader = AnyReader([folder], default_typestore=typestore())
            self.reader.open()
        except Exception as exc:  # rosbags raises many kinds for foreign or cut files
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise BagError(f'{folder} is not a readable bag ({reason})') from None
        custom = getattr(self.reader.readers[0], 'custom_data', None) or {}
        self.custom_data = dict(custom)

    @property
    def connections(self):
        return self.reader.connections

    @property
    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self.reader.connections}

    def episodes(self) -> list[dict]:
        """The episode index: from metadata, or rebuilt from the ``episode`` topic."""
        if EPISODES_KEY in self.custom_data:
            try:
                return json.loads(self.custom_data[EPISODES_KEY])
            except ValueError:
                pass
        index = EpisodeIndex()
        wanted = [c for c in self.reader.connections
                  if split_topic(c.topic)[1] in ('episode', 'odom', 'rotor_cmd')]
        for c, stamp, data in self._iter(wanted):
            index.observe(c.topic, stamp, data)
        return index.entries()

    def _iter(self, connections, start=None, stop=None):
        try:
            yield from self.reader.messages(connections=connections, start=start, stop=stop)
        except BagError:
            raise
        except Exception as exc:
            reason = (str(exc).strip().splitlines() or [type(exc).__name__])[0]
            raise BagError(f'{self.path}: cannot read its messages ({reason})') from None

    def messages(self, topics: Iterable[str] | None = None, start_ns: int | None = None,
                 stop_ns: int | None = None):
        """(topic, type, bag time ns, raw CDR bytes) in bag time order."""
        wanted = None if topics is None else set(topics)
        conns = [c for c in self.reader.connections if wanted is None or c.topic in wanted]
        for c, stamp, data in self._iter(conns, start_ns, stop_ns):
            yield c.topic, c.msgtype, stamp, data

    def decode(self, data, msgtype: str):
        try:
            return self.reader.deserialize(data, msgtype)
        except Exception as exc:
            raise BagError(f'{self.path}: a {msgtype} message does not decode ({exc})') \
                from None

    def close(self) -> None:
        self.reader.close()

    def __enter__(self) -> 'Bag':
        return self

    def __exit__(self, *exc) -> None:
        self.close()


def select_episodes(episodes: list[dict], episode: int | None,
                    namespace: str | None = None) -> list[dict]:
    """The index entries of episode ``episode`` (all when None), in one namespace or all."""
    chosen = [e for e in episodes if (episode is None or e['episode'] == episode)
              and (namespace is None or e['namespace'] == namespace.rstrip('/'))]
    if episode is not None and not chosen:
        have = sorted({e['episode'] for e in episodes})
        raise BagError(f'episode {episode} is not in the bag (episodes: '
                       f'{_ranges(have) or "none"})')
    return chosen


def _ranges(values: list[int]) -> str:
    if not values:
        return ''
    return f'{values[0]}..{values[-1]}' if values == list(range(values[0], values[-1] + 1)) \
        else ', '.join(map(str, values))


def default_bag_name() -> str:
    return time.strftime('rosbag2_%Y_%m_%d-%H_%M_%S')
