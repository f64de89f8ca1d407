"""Reports from bags: per episode and overall, distance to target, rotor speed, reward with its
PID components and attention weights, and disturbance, as PNG figures and a CSV/Markdown
summary (``quad-rl report <bag>``). ROS-free: bags are read with rosbags."""

from __future__ import annotations

import json
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

from quad_rl.bags.index import describe_missed
from quad_rl.bags.reader import Bag
from quad_rl.bags.topics import BagError, split_topic, vehicle_namespace
from quad_rl.files import write_atomically, write_csv

DEFAULT_TARGET_M = (0.0, 0.0, 1.0)


@dataclass
class Series:
    """Samples of one quantity: bag times (ns) and values, one row per sample."""

    t: list = field(default_factory=list)
    v: list = field(default_factory=list)

    def arrays(self, start: int, stop: int | None) -> tuple[np.ndarray, np.ndarray]:
        t = np.asarray(self.t, dtype=np.int64)
        keep = (t >= start) & (t < stop if stop is not None else True)
        v = np.asarray(self.v, dtype=float)
        return (t[keep] - start) * 1e-9, (v[keep] if len(v) else v)


@dataclass
class GraphData:
    position: Series = field(default_factory=Series)
    rotor: Series = field(default_factory=Series)
    reward: Series = field(default_factory=Series)
    force: Series = field(default_factory=Series)
    wind: Series = field(default_factory=Series)
    reward_names: list = field(default_factory=list)
    target_m: tuple = DEFAULT_TARGET_M
    reward_mode: str = ''
    rotor_commanded: bool = False  # a fleet's: the rotor_cmd speeds, not the simulator's


REPORTED = ('odom', 'rotor_speed', 'reward', 'reward/description', 'disturbance/wrench',
            'disturbance/wind')
FLEET_REPORTED = ('fleet/state', 'fleet/rotor_cmd', 'fleet/reward',
                  'fleet/reward/description', 'fleet/disturbance')


def load(bag: Bag) -> dict[str, GraphData]:
    """Everything a report needs, per namespace; a fleet's per vehicle (``/quad_<n>``), its
    rotor speeds the commanded ones (a fleet's state does not carry them)."""
    graphs: dict[str, GraphData] = {}
    fleets: dict[str, dict] = {}  # fleet namespace -> its reward description
    for topic, msgtype, stamp, data in bag.messages():
        ns, rel = split_topic(topic)
        if rel in FLEET_REPORTED:
            _load_fleet(graphs, fleets.setdefault(ns, {}), rel, stamp, bag.decode(data, msgtype))
            continue
        g = graphs.setdefault(ns, GraphData())
        if rel not in REPORTED:
            continue
        msg = bag.decode(data, msgtype)
        if rel == 'odom':
            p = msg.pose.pose.position
            g.position.t.append(stamp)
            g.position.v.append((p.x, p.y, p.z))
        elif rel == 'rotor_speed':
            g.rotor.t.append(stamp)
            g.rotor.v.append(float(np.mean(msg.velocity)) if len(msg.velocity) else np.nan)
        elif rel == 'reward':
            if not g.reward_names:
                g.reward_names = list(msg.name)
            if list(msg.name) == g.reward_names:
                g.reward.t.append(stamp)
                g.reward.v.append(list(msg.position))
        elif rel == 'reward/description':
            _describe(g, msg.data)
        elif rel == 'disturbance/wrench':
            f = msg.wrench.force
            g.force.t.append(stamp)
            g.force.v.append((f.x, f.y, f.z))
        else:
            w = msg.vector
            g.wind.t.append(stamp)
            g.wind.v.append((w.x, w.y, w.z))
    for fleet in fleets.values():
        for vehicle in fleet.get('vehicles', []):
            if vehicle in graphs:
                _describe(graphs[vehicle], fleet['description'])
    return {ns: g for ns, g in graphs.items() if g.position.t or g.reward.t}


def _describe(g: GraphData, text: str) -> None:
    """The target and reward mode of a reward description (JSON)."""
    try:
        info = json.loads(text)
        g.target_m = tuple(info['parameters']['target_position_m'])
        g.reward_mode = info.get('mode', '')
    except (ValueError, KeyError, TypeError):
        pass


def _load_fleet(graphs: dict[str, GraphData], fleet: dict, rel: str, stamp: int, msg) -> None:
    """One fleet message into its vehicles' series."""
    def vehicle(name: str) -> GraphData:
        return graphs.setdefault(vehicle_namespace(name), GraphData())
    if rel == 'fleet/state':
        for name, tf in zip(msg.joint_names, msg.transforms):
            g = vehicle(name)
            g.position.t.append(stamp)
            g.position.v.append((tf.translation.x, tf.translation.y, tf.translation.z))
    elif rel == 'fleet/rotor_cmd':
        speeds = np.asarray(msg.velocity, float)
        for k in range(0, len(msg.name) - 3, 4):
            g = vehicle(msg.name[k])
            g.rotor_commanded = True
            g.rotor.t.append(stamp)
            g.rotor.v.append(float(np.mean(speeds[k:k + 4])) if len(speeds) >= k + 4
                             else np.nan)
    elif rel == 'fleet/reward':  # quad_<n>/<reward record name> per listed vehicle
        records: dict[str, tuple[list, list]] = {}  # by vehicle namespace
        for name, value in zip(msg.name, msg.position):
            names, values = records.setdefault(vehicle_namespace(name), ([], []))
            names.append(name.partition('/')[2])
            values.append(value)
        for ns, (names, values) in records.items():
            g = graphs.setdefault(ns, GraphData())
            if not g.reward_names:
                g.reward_names = names
            if names == g.reward_names:
                g.reward.t.append(stamp)
                g.reward.v.append(values)
    elif rel == 'fleet/reward/description':
        try:
            fleet['vehicles'] = ['/' + v for v in json.loads(msg.data)['vehicles']]
            fleet['description'] = msg.data
        except (ValueError, KeyError, TypeError):
            pass
    else:  # fleet/disturbance: wrench force, wind in twist.linear
        for name, wrench, twist in zip(msg.joint_names, msg.wrench, msg.twist):
            g = vehicle(name)
            g.force.t.append(stamp)
            g.force.v.append((wrench.force.x, wrench.force.y, wrench.force.z))
            g.wind.t.append(stamp)
            g.wind.v.append((twist.linear.x, twist.linear.y, twist.linear.z))


def _windows(bag: Bag, graphs: dict[str, GraphData]) -> list[dict]:
    episodes = [e for e in bag.episodes() if e['namespace'] in graphs]
    if not episodes:  # no episode topic recorded: one stretch per graph
        return [{'namespace': ns, 'episode': 'all', 'seed': None, 'outcome': '',
                 'start_ns': min(g.position.t or g.reward.t), 'stop_ns': None}
                for ns, g in graphs.items()]
    out = []
    for e in episodes:
        later = [x['start_ns'] for x in episodes
                 if x['namespace'] == e['namespace'] and x['start_ns'] > e['start_ns']]
        out.append(dict(e, stop_ns=min(later) if later else None))
    return out


def _column(g: GraphData, name: str, values: np.ndarray) -> np.ndarray:
    if name in g.reward_names and len(values):
        return values[:, g.reward_names.index(name)]
    return np.zeros(0)


def episode_rows(graphs: dict[str, GraphData], windows: list[dict]) -> list[dict]:
    rows = []
    for w in windows:
        g = graphs[w['namespace']]
        t, pos = g.position.arrays(w['start_ns'], w['stop_ns'])
        dist = np.linalg.norm(pos - np.asarray(g.target_m), axis=1) if len(pos) else pos
        _, rotor = g.rotor.arrays(w['start_ns'], w['stop_ns'])
        _, rew = g.reward.arrays(w['start_ns'], w['stop_ns'])
        _, force = g.force.arrays(w['start_ns'], w['stop_ns'])
        _, wind = g.wind.arrays(w['start_ns'], w['stop_ns'])
        last = t >= (t[-1] - 5.0) if len(t) else t
        reward = _column(g, 'reward', rew)
        row = {'namespace': w['namespace'] or '/', 'episode': w['episode'],
               'seed': w.get('seed'), 'outcome': w.get('outcome', ''), 'states': len(t),
               'duration_s': float(t[-1]) if len(t) else 0.0,
               'distance_start_m': float(dist[0]) if len(dist) else np.nan,
               'distance_end_m': float(dist[-1]) if len(dist) else np.nan,
               'distance_last_5s_m': float(dist[last].mean()) if len(dist) else np.nan,
               'rotor_speed_mean_rad_s': float(np.nanmean(rotor)) if len(rotor) else np.nan,
               # the episode's first reward only starts the evaluators (see the reward node)
               'return': float(reward[1:].sum()) if len(reward) else np.nan,
               'reward_mean': float(reward[1:].mean()) if len(reward) > 1 else np.nan,
               'force_mean_n': float(np.linalg.norm(force, axis=1).mean())
               if len(force) else np.nan,
               'wind_mean_mps': float(np.linalg.norm(wind, axis=1).mean())
               if len(wind) else np.nan}
        for name in g.reward_names[2:]:
            values = _column(g, name, rew)
            row[f'{name}_mean'] = float(values.mean()) if len(values) else np.nan
        rows.append(row)
    return rows


def _fmt(value) -> str:
    if isinstance(value, float):
        return 'n/a' if np.isnan(value) else f'{value:.4g}'
    return '' if value is None else str(value)


def write_summary(rows: list[dict], out: Path, bag_path: Path,
                  warnings: list[str] = ()) -> None:
    keys = list(dict.fromkeys(k for r in rows for k in r))
    numeric = [k for k in keys if all(isinstance(r.get(k), (int, float)) and
                                      not isinstance(r.get(k), bool) for r in rows)
               and k not in ('episode', 'seed')]
    overall = {k: '' for k in keys}
    overall.update(namespace='all', episode='overall', states=sum(r['states'] for r in rows))
    for k in numeric:
        if k != 'states':
            values = np.array([r[k] for r in rows], float)
            # n/a where no episode has the value (a PID bag's reward), without a warning
            overall[k] = float(np.nanmean(values)) if (~np.isnan(values)).any() else np.nan

    write_csv(out / 'summary.csv', [{k: _fmt(r.get(k)) for k in keys} for r in rows + [overall]])
    shown = [k for k in ('namespace', 'episode', 'seed', 'outcome', 'states', 'duration_s',
                         'distance_start_m', 'distance_last_5s_m', 'rotor_speed_mean_rad_s',
                         'return', 'force_mean_n', 'wind_mean_mps') if k in keys]
    lines = [f'# Report of `{bag_path.name}`', '',
             f'{len(rows)} episode(s). Distances to the target in m, rotor speed in rad/s; '
             'mean over episodes in the last row. All columns (PID components `q_i`, '
             'attention weights `weight_i`) are in summary.csv.', '',
             '| ' + ' | '.join(shown) + ' |', '|' + '---|' * len(shown)]
    for r in rows + [overall]:
        lines.append('| ' + ' | '.join(_fmt(r.get(k)) for k in shown) + ' |')
    if rows and all(np.isnan(r['return']) for r in rows):
        lines += ['', f'{NO_REWARD[0].upper()}{NO_REWARD[1:]} (a PID flight, or a graph '
                  'without a reward node): the reward columns are n/a.']
    if warnings:
        lines += [''] + [f'**Not in the bag:** {w}' for w in warnings]
    write_atomically(out / 'summary.md', lambda tmp: Path(tmp).write_text(
        '\n'.join(lines) + '\n'))


def _label(w: dict) -> str:
    ns = w['namespace'].strip('/')
    return f'{ns + " " if ns else ""}ep {w["episode"]}'


NO_REWARD = 'no reward in this bag'


def plot_overview(graphs, windows, path: Path, max_lines: int = 20) -> None:
    fig = overview_figure(graphs, windows, max_lines)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100))
    _close(fig)


def _close(fig) -> None:
    import matplotlib.pyplot as plt
    plt.close(fig)


def _no_reward(ax) -> None:
    """A bag without a reward topic (a PID flight) gets no reward panel: the place says so."""
    ax.set_axis_off()
    ax.text(0.5, 0.5, NO_REWARD, ha='center', va='center', transform=ax.transAxes)


def overview_figure(graphs, windows, max_lines: int = 20):
    """The overview: distance, rotor speed, training reward and disturbance of each episode."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(2, 2, sharex=True, figsize=(11, 7), constrained_layout=True)
    (ax_d, ax_r), (ax_w, ax_f) = axes
    for w in windows[:max_lines]:
        g = graphs[w['namespace']]
        t, pos = g.position.arrays(w['start_ns'], w['stop_ns'])
        if len(pos):
            ax_d.plot(t, np.linalg.norm(pos - np.asarray(g.target_m), axis=1), label=_label(w))
        t, rotor = g.rotor.arrays(w['start_ns'], w['stop_ns'])
        ax_r.plot(t, rotor, lw=1)
        t, rew = g.reward.arrays(w['start_ns'], w['stop_ns'])
        reward = _column(g, 'reward', rew)
        if len(reward) > 1:
            ax_w.plot(t[1:], reward[1:], lw=1)
        t, force = g.force.arrays(w['start_ns'], w['stop_ns'])
        if len(force) and np.any(force):
            ax_f.plot(t, np.linalg.norm(force, axis=1), lw=1)
        t, wind = g.wind.arrays(w['start_ns'], w['stop_ns'])
        if len(wind):
            ax_f.plot(t, np.linalg.norm(wind, axis=1), '--', lw=1)
    ax_d.set(ylabel='distance to target [m]', title='distance to target')
    ax_r.set(ylabel='mean rotor speed [rad/s]', title='rotor speed')
    if any(g.reward.t for g in graphs.values()):
        ax_w.set(ylabel='reward', title='training reward', xlabel='time in episode [s]')
    else:
        _no_reward(ax_w)
    ax_f.set(ylabel='|force| [N] (solid), |wind| [m/s] (dashed)', title='disturbance',
             xlabel='time in episode [s]')
    if len(windows) <= 10:
        ax_d.legend(fontsize=7)
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    return fig


def plot_episode(g: GraphData, w: dict, path: Path) -> None:
    fig = episode_figure(g, w)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=100))
    _close(fig)


def episode_figure(g: GraphData, w: dict):
    """One episode: distance and errors, rotor speed, and the disturbance; with a reward
    topic also the reward, the PID evaluators and the attention weights."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    rewarded = bool(g.reward.t)
    fig, axes = plt.subplots(3 if rewarded else 2, 2, sharex=True,
                             figsize=(11, 8 if rewarded else 5.5), constrained_layout=True)
    start, stop = w['start_ns'], w['stop_ns']
    t, pos = g.position.arrays(start, stop)
    ax = axes[0, 0]
    if len(pos):
        ax.plot(t, np.linalg.norm(pos - np.asarray(g.target_m), axis=1), 'k', label='distance')
        for i, name in enumerate('xyz'):
            ax.plot(t, pos[:, i] - g.target_m[i], lw=0.8, label=f'{name} error')
    ax.set(ylabel='[m]', title='distance to target')
    ax.legend(fontsize=7)
    t, rotor = g.rotor.arrays(start, stop)
    axes[0, 1].plot(t, rotor)
    axes[0, 1].set(ylabel='[rad/s]', title='mean rotor speed'
                   + (' (commanded)' if g.rotor_commanded else ''))
    if rewarded:
        _reward_panels(g, start, stop, axes[1, 0], axes[1, 1], axes[2, 0])
    else:
        _no_reward(axes[1, 1])
    ax = axes[2, 1] if rewarded else axes[1, 0]
    t, force = g.force.arrays(start, stop)
    if len(force):
        ax.plot(t, np.linalg.norm(force, axis=1), label='|force| [N]')
    t, wind = g.wind.arrays(start, stop)
    if len(wind):
        ax.plot(t, np.linalg.norm(wind, axis=1), label='|wind| [m/s]')
    ax.set(title='disturbance')
    if ax.lines:
        ax.legend(fontsize=7)
    for ax in axes[-1]:
        ax.set_xlabel('time in episode [s]')
    for ax in axes.flat:
        ax.grid(alpha=0.3)
    fig.suptitle(f'{_label(w)} (seed {w.get("seed")}, {w.get("outcome") or "?"})')
    return fig


def _reward_panels(g: GraphData, start: int, stop: int | None, ax_reward, ax_q,
                   ax_weights) -> None:
    t, rew = g.reward.arrays(start, stop)
    for name, style in (('reward', '-'), ('env_reward', '--')):
        values = _column(g, name, rew)
        if len(values) > 1:
            ax_reward.plot(t[1:], values[1:], style, label=name)
    ax_reward.set(title=f'reward ({g.reward_mode or "?"} mode)')
    ax_reward.legend(fontsize=7)
    for prefix, ax, title in (('q_', ax_q, 'PID evaluators Q_i'),
                              ('weight_', ax_weights, 'attention weights')):
        for name in [n for n in g.reward_names if n.startswith(prefix)]:
            values = _column(g, name, rew)
            if len(values) > 1:
                ax.plot(t[1:], values[1:], lw=1, label=name)
        ax.set(title=title)
        if ax.lines:
            ax.legend(fontsize=7, ncol=5)


def write_report(bag_path: Path | str, out: Path | str, episode_figures: int = 10) -> dict:
    """Figures and summary of one bag into ``out``; returns {'rows': ..., 'files': ...,
    'warnings': what the bag says it missed, one line per namespace}."""
    out = Path(out)
    with Bag(bag_path) as bag:
        graphs = load(bag)
        if not graphs:
            raise BagError(f'{bag.path} holds no odom or reward messages to report on')
        windows = _windows(bag, graphs)
        path = bag.path
        warnings = describe_missed(bag.missed())
    rows = episode_rows(graphs, windows)
    files = [out / 'summary.csv', out / 'summary.md', out / 'overview.png']
    write_summary(rows, out, path, warnings)
    plot_overview(graphs, windows, out / 'overview.png')
    for w in windows[:episode_figures]:
        ns = w['namespace'].strip('/').replace('/', '_')
        name = f'episode_{ns + "_" if ns else ""}{w["episode"]}.png'
        plot_episode(graphs[w['namespace']], w, out / name)
        files.append(out / name)
    return {'rows': rows, 'files': files, 'warnings': warnings}
