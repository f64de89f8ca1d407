"""Reading a bag back: rosbags' AnyReader over a rosbag2 folder, repaired first when its
writer died, with the episode index and one-line errors."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Iterable

from quad_rl.bags.index import EPISODES_KEY, INDEXED_TOPICS, MISSED_KEY, EpisodeIndex
from quad_rl.bags.repair import reindex
from quad_rl.bags.topics import BagError, split_topic, typestore
from quad_rl.config import first_line


def _first_line(exc: Exception) -> str:
    return first_line(exc) or type(exc).__name__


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
            try:
                self.repaired = reindex(folder)
            except BagError:
                raise
            except Exception as exc:  # a damaged record mcap cannot read (a flipped bit)
                for tmp in folder.glob('.*.reindex'):
                    tmp.unlink(missing_ok=True)
                raise BagError(f'{folder} has no metadata.yaml and cannot be reindexed '
                               f'({_first_line(exc)})') from None
        try:
            self.reader = AnyReader([folder], default_typestore=typestore())
            self.reader.open()
        except Exception as exc:  # rosbags raises many kinds for foreign or cut files
            raise BagError(f'{folder} is not a readable bag ({_first_line(exc)})') from None
        # metadata.yaml's custom_data (the episode index): this rosbags keeps it in its
        # storage's metadata; missed, the index was rebuilt from every state (seconds).
        metadata = getattr(getattr(self.reader.readers[0], 'storage', None), 'metadata', None)
        custom = getattr(metadata, 'custom', None) or {}
        self.custom_data = dict(custom)
        self._index: EpisodeIndex | None = None  # rebuilt from the messages when needed

    @property
    def connections(self):
        return self.reader.connections

    @property
    def topics(self) -> dict[str, str]:
        return {c.topic: c.msgtype for c in self.reader.connections}

    def episodes(self) -> list[dict]:
        """The episode index: from metadata, or rebuilt from the ``episode`` topic."""
        return self._from_metadata(EPISODES_KEY, EpisodeIndex.entries)

    def missed(self) -> dict[str, dict] | None:
        """What the recorder did not record (:meth:`EpisodeIndex.missed`), per namespace;
        None for a bag whose metadata has the episode index but not this (a recorder from
        before it was counted: rebuilding it would read every state)."""
        if MISSED_KEY not in self.custom_data and EPISODES_KEY in self.custom_data:
            return None
        return self._from_metadata(MISSED_KEY, EpisodeIndex.missed)

    def _from_metadata(self, key: str, rebuild):
        if key in self.custom_data:
            try:
                return json.loads(self.custom_data[key])
            except ValueError:
                pass
        if self._index is None:
            self._index = EpisodeIndex()
            wanted = [c for c in self.reader.connections
                      if split_topic(c.topic)[1] in INDEXED_TOPICS]
            for c, stamp, data in self._iter(wanted):
                self._index.observe(c.topic, stamp, data)
        return rebuild(self._index)

    def _iter(self, connections, start=None, stop=None):
        try:
            yield from self.reader.messages(connections=connections, start=start, stop=stop)
        except BagError:
            raise
        except Exception as exc:
            raise BagError(f'{self.path}: cannot read its messages ({_first_line(exc)})') \
                from None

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
