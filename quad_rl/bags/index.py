"""The episode index of a bag: each namespace's episodes, built from the ``episode``, ``odom``
and ``rotor_cmd`` messages (a fleet's from ``fleet/episode``, ``fleet/state`` and
``fleet/rotor_cmd``, per vehicle), stored as JSON in metadata.yaml's ``custom_data``, and the
selection of episodes from it."""

from __future__ import annotations

import bisect
import json
from array import array

from quad_rl.bags.topics import (BagError, fleet_episode_records, fleet_vehicles, split_topic,
                                 string_data)

EPISODES_KEY = 'quad_rl.episodes'
"""The ``custom_data`` key of the index in metadata.yaml."""
MISSED_KEY = 'quad_rl.missed'
"""The ``custom_data`` key of what the recorder missed (:meth:`EpisodeIndex.missed`)."""
INDEXED_TOPICS = ('episode', 'odom', 'rotor_cmd', 'fleet/episode', 'fleet/state',
                  'fleet/rotor_cmd')
"""The relative topics :meth:`EpisodeIndex.observe` reads."""


class EpisodeIndex:
    """Episodes of each namespace, from the simulator's ``episode`` messages, the ``odom``
    states and the ``rotor_cmd`` commands. Topics of one graph arrive in any order relative to
    each other, so states are assigned to episodes by stamp when the index is read. An
    end record (:func:`~quad_rl.bags.topics.episode_end_record`) on ``episode`` sets its
    episode's outcome. A fleet's vehicles are indexed as graphs of their own, ``/quad_<n>``:
    their episodes from the fleet's ``fleet/episode`` records, their states from the
    ``fleet/state`` messages that list them, and their commands are the fleet's (one for
    all); the states missing are counted on the fleet's namespace, whose every
    ``fleet/state`` is one control period after the one before."""

    def __init__(self):
        self._starts: dict[str, list[dict]] = {}
        self._ends: dict[str, dict[int, dict]] = {}
        self._states: dict[str, array] = {}
        self._commands: dict[str, array] = {}
        # Sim time of every state message of a graph (odom) or a fleet (fleet/state), for
        # the states missing; which fleet each vehicle of a fleet/state is in.
        self._streams: dict[str, array] = {}
        self._fleet_of: dict[str, str] = {}

    def observe(self, topic: str, stamp_ns: int, data) -> None:
        ns, rel = split_topic(topic)
        if rel in ('episode', 'fleet/episode'):
            try:
                info = json.loads(string_data(data))
                for vehicle, record in (fleet_episode_records(info) if rel == 'fleet/episode'
                                        else [(ns, info)]):
                    self._record(vehicle, record)
            except (ValueError, KeyError, TypeError):
                pass  # not ours: no index entry
        elif rel == 'odom':
            self._states.setdefault(ns, array('q')).append(stamp_ns)
            self._streams.setdefault(ns, array('q')).append(stamp_ns)
        elif rel == 'rotor_cmd' or rel == 'fleet/rotor_cmd':
            self._commands.setdefault(ns, array('q')).append(stamp_ns)
        elif rel == 'fleet/state':
            try:
                vehicles = fleet_vehicles(data)
            except ValueError:
                return  # a broken message is in no episode
            for vehicle in vehicles:
                self._fleet_of[vehicle] = ns
                self._states.setdefault(vehicle, array('q')).append(stamp_ns)
            self._streams.setdefault(ns, array('q')).append(stamp_ns)

    def _record(self, ns: str, info: dict) -> None:
        if 'outcome' in info:
            self._ends.setdefault(ns, {})[int(info['start_stamp_ns'])] = {
                'outcome': str(info['outcome']), 'reason': str(info.get('reason', ''))}
            return
        self._starts.setdefault(ns, []).append(
            {'episode': int(info['episode']), 'seed': info.get('seed'),
             'position_m': info.get('position_m'), 'start_ns': int(info['start_stamp_ns'])})

    def entries(self) -> list[dict]:
        """One dict per episode: namespace, episode, seed, position_m (start), start_ns,
        end_ns (its last state), states, outcome, and for a fleet's vehicle its fleet's
        namespace as ``fleet``. The outcome is what a bag can know: 'ended'
        when the episode's last state got no command (the learner ended it: terminated,
        truncated or done), 'cut short' when it did (the bag stopped while it ran on); an end
        record's outcome (and its reason, as ``reason``) wins over both."""
        out = []
        for ns, starts in sorted(self._starts.items()):
            starts = sorted(starts, key=lambda e: e['start_ns'])
            states = sorted(self._states.get(ns, ()))
            commands = set(self._commands.get(self._fleet_of.get(ns, ns), ()))
            for i, e in enumerate(starts):
                stop = starts[i + 1]['start_ns'] if i + 1 < len(starts) else None
                lo = bisect.bisect_left(states, e['start_ns'])
                hi = len(states) if stop is None else bisect.bisect_left(states, stop)
                end = states[hi - 1] if hi > lo else e['start_ns']
                cut = stop is None and end in commands
                entry = {'namespace': ns, **e, 'end_ns': end, 'states': hi - lo,
                         'outcome': 'cut short' if cut else 'ended'}
                if ns in self._fleet_of:  # its messages are its fleet's
                    entry['fleet'] = self._fleet_of[ns]
                record = self._ends.get(ns, {}).get(e['start_ns'])
                if record is not None:
                    entry['outcome'] = record['outcome']
                    if record['reason']:
                        entry['reason'] = record['reason']
                out.append(entry)
        return out

    def missed(self) -> dict[str, dict]:
        """What is not in the bag, per namespace (only those with something missing):
        ``episodes``, the episode numbers whose start record was not recorded (the
        simulator counts them from 0); ``states_outside_episodes``, states recorded before
        the first recorded start (in no index entry); ``states_missing``, states that sim
        time says were published after the first recorded one and are not here (every state
        is one control period after the one before it, across resets too; the period is
        the smallest step between recorded states)."""
        out = {}
        for ns in sorted(set(self._starts) | set(self._states) | set(self._streams)):
            numbers = {e['episode'] for e in self._starts.get(ns, [])}
            states = sorted(set(self._states.get(ns, ())))
            first = min((e['start_ns'] for e in self._starts.get(ns, [])), default=None)
            stream = sorted(set(self._streams.get(ns, ())))
            steps = [b - a for a, b in zip(stream, stream[1:])]
            dt = min(steps, default=0)
            missed = {
                'episodes': sorted(set(range(max(numbers) + 1)) - numbers) if numbers else [],
                'states_outside_episodes': (len(states) if first is None
                                            else bisect.bisect_left(states, first)),
                'states_missing': sum(round(s / dt) - 1 for s in steps) if dt else 0}
            if any(missed.values()):
                out[ns] = missed
        return out


def describe_missed(missed: dict[str, dict] | None) -> list[str]:
    """One line per namespace of :meth:`EpisodeIndex.missed` (none when it is unknown)."""
    lines = []
    for ns, m in (missed or {}).items():
        parts = []
        if m['episodes']:
            parts.append(f'the start of episode(s) {_ranges(m["episodes"])} was not recorded')
        if m['states_outside_episodes']:
            parts.append(f'{m["states_outside_episodes"]} state(s) recorded before the first '
                         'recorded episode start are in no episode')
        if m['states_missing']:
            parts.append(f'{m["states_missing"]} state(s) are missing')
        lines.append(f'{ns or "/"}: {"; ".join(parts)} (the recorder joined late or fell '
                     'behind: a graph that waits for recorder/matched is recorded whole)')
    return lines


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
