"""A bag whose writer died (``kill -9``, power cut): no metadata.yaml, no MCAP summary, and
the last MCAP file cut inside a record. :func:`reindex` makes it readable again."""

from __future__ import annotations

import fcntl
import os
import struct
from io import BytesIO
from pathlib import Path
from typing import Iterator

from quad_rl.bags.index import EpisodeIndex
from quad_rl.bags.topics import BagError
from quad_rl.bags.writer import McapFile, bag_metadata, new_connection, write_metadata

MCAP_MAGIC = b'\x89MCAP0\r\n'
CHUNK_BYTES = 1 << 20
"""Chunk size of the rewritten files."""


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
    from rosbags.rosbag2.storage_mcap import get_qos
    folder = Path(folder)
    files = sorted(folder.glob('*.mcap'), key=lambda p: (len(p.name), p.name))
    if not files:
        raise BagError(f'{folder} holds no metadata.yaml and no .mcap file: not a bag')
    connections, counts, episodes, done = {}, {}, EpisodeIndex(), []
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
            out = McapFile(tmp, compressed=True, lock=False)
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
                        if topic not in connections:
                            msgtype, msgdef = schemas[sid]
                            connections[topic] = new_connection(
                                len(connections) + 1, topic, msgtype, msgdef, get_qos(meta))
                            counts[topic] = 0
                        if topic not in out.topics:
                            out.add(connections[topic])
                        out.write(connections[topic], stamp, data)
                        counts[topic] += 1
                        episodes.observe(topic, stamp, data)
                        if out.pending_bytes() >= CHUNK_BYTES:
                            out.flush()
            info = dict(out.info(), path=path.name)
            out.close(bag_metadata(done + [info], connections.values(), counts, episodes, {}))
            done.append(info)
        os.replace(tmp, path)
    write_metadata(folder, bag_metadata(done, connections.values(), counts, episodes, {}))
    return sum(counts.values())
