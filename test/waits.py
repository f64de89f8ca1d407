"""Waiting in tests on something observable, with a deadline and a message, instead of a sleep
that hopes the other side is done by then: on a loaded 2-core machine it often is not."""

from __future__ import annotations

import struct
import time
from collections import Counter
from pathlib import Path


def wait_for(condition, timeout_s: float, what: str, detail=None) -> None:
    """Poll ``condition()`` until it holds; past ``timeout_s`` fail saying that ``what`` did
    not happen, with ``detail()`` (what was seen instead) when given."""
    deadline = time.monotonic() + timeout_s
    while not condition():
        if time.monotonic() > deadline:
            raise AssertionError(f'{what}: not within {timeout_s:g} s'
                                 + (f' ({detail()})' if detail is not None else ''))
        time.sleep(0.05)


def recorded_counts(folder: Path) -> Counter:
    """Messages per topic in the complete chunks of a bag that may still be being recorded:
    what the recorder has received and flushed so far (every ``flush_period_s``). mcap's
    stream reader yields each complete record and stops at the one being written, which may
    also show as a chunk whose bytes are there only in part (a zstd frame cut short: seen
    once under load)."""
    from mcap.exceptions import EndOfFile
    from mcap.records import Channel, Message
    from mcap.stream_reader import StreamReader
    from zstandard import ZstdError
    counts = Counter()
    for path in sorted(Path(folder).glob('*.mcap')):
        topics = {}  # channel ids are per file
        with open(path, 'rb') as f:
            try:
                for record in StreamReader(f).records:
                    if isinstance(record, Channel):
                        topics[record.id] = record.topic
                    elif isinstance(record, Message):
                        counts[topics[record.channel_id]] += 1
            except (EndOfFile, struct.error, ZstdError):
                pass
    return counts
