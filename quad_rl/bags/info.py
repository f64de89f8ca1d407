"""``quad-rl info BAG``: what a bag holds, in the layout of ``ros2 bag info`` (files, size,
duration, topics with types and counts), plus the episode index and what the recorder
missed."""

from __future__ import annotations

from quad_rl.bags.index import describe_missed
from quad_rl.bags.reader import Bag


def _size(n: int) -> str:
    for unit in ('B', 'KiB', 'MiB', 'GiB'):
        if n < 1024 or unit == 'GiB':
            return f'{n:.1f} {unit}' if unit != 'B' else f'{n} B'
        n /= 1024
    return ''


def bag_info(path) -> str:
    """The text ``quad-rl info`` prints; a one-line BagError for a bad bag."""
    with Bag(path) as bag:
        reader = bag.reader
        folder = bag.path
        files = sorted(folder.glob('*.mcap'))
        counts = {c.topic: (c.msgtype, c.msgcount) for c in bag.connections}
        total = reader.message_count
        start, end = (reader.start_time, reader.end_time) if total else (0, 0)
        episodes = bag.episodes()
        missed = describe_missed(bag.missed())
    width = max((len(t) for t in counts), default=0)
    lines = [f'Files:             {", ".join(f.name for f in files)}',
             f'Bag size:          {_size(sum(f.stat().st_size for f in files))}',
             'Storage id:        mcap',
             f'Duration:          {(end - start) * 1e-9:.3f} s (sim time)',
             f'Start:             {start * 1e-9:.3f} s',
             f'End:               {end * 1e-9:.3f} s',
             f'Messages:          {total}',
             'Topic information:']
    lines += [f'  {topic:{width}s}  {msgtype}  {count}'
              for topic, (msgtype, count) in sorted(counts.items())]
    lines.append(f'Episodes:          {len(episodes)}')
    for e in episodes:
        seed = '' if e.get('seed') is None else f', seed {e["seed"]}'
        reason = f' ({e["reason"]})' if e.get('reason') else ''
        lines.append(f'  {e["namespace"] or "/"} episode {e["episode"]}: {e["states"]} '
                     f'states, {e["start_ns"] * 1e-9:.3f}..{e["end_ns"] * 1e-9:.3f} s'
                     f'{seed}, {e["outcome"]}{reason}')
    lines += [f'Not in the bag:    {line}' for line in missed]
    return '\n'.join(lines)
