"""``quad-rl disturbances``: sample disturbance models to CSV and a Fig. 3-style PNG."""

from __future__ import annotations

import argparse
import math
import os
import sys
import tempfile
from pathlib import Path
from typing import Callable, Sequence

import numpy as np

from quad_rl.config import (ConfigError, episode_seed, load_ros_yaml, require,
                            require_positive)
from quad_rl.disturbances.params import NODE_NAME, parse_ros_parameters
from quad_rl.disturbances import (DEFAULT_DT_S, MODEL_NAMES, ComposedDisturbance, DisturbanceInput,
                                  build_disturbance)

UNITS = {'force': ('N', 'force (N)'), 'wind': ('mps', 'wind (m/s)')}


class _Parser(argparse.ArgumentParser):
    """argparse whose usage errors are one line on stderr (exit 2), like ConfigErrors."""

    def error(self, message: str) -> None:  # type: ignore[override]
        self.exit(2, f'{self.prog}: error: {message}\n')


def build_parser(prog: str = 'quad-rl disturbances') -> argparse.ArgumentParser:
    """The command line of ``quad-rl disturbances``, named ``prog`` in usage and errors."""
    parser = _Parser(prog=prog, description='Sample disturbance models over time and write '
                     'a CSV and a figure (one panel per model, against simulation step).')
    parser.add_argument('--model', action='append', metavar='NAME',
                        help=f'model to sample, repeatable ({", ".join(MODEL_NAMES)}, or a '
                        'section name of --config); default: all six, or the models of '
                        '--config')
    parser.add_argument('--config', metavar='YAML',
                        help=f'ROS 2 parameter file with a `{NODE_NAME}:` section')
    parser.add_argument('--duration', type=float, default=20.0, help='sampled time (s)')
    parser.add_argument('--dt', type=float, default=DEFAULT_DT_S, help='control step (s)')
    parser.add_argument('--seed', type=int, default=None,
                        help='run seed (default: the config seed, else 0)')
    parser.add_argument('--episode', type=int, default=0,
                        help='episode index; models are seeded with episode_seed(seed, episode)')
    parser.add_argument('--position', type=float, nargs=3, default=[0.0, 0.0, 1.0],
                        metavar=('X', 'Y', 'Z'), help='vehicle position, world frame (m)')
    parser.add_argument('--velocity', type=float, nargs=3, default=[0.0, 0.0, 0.0],
                        metavar=('VX', 'VY', 'VZ'), help='vehicle velocity, world frame (m/s)')
    parser.add_argument('--csv', type=Path, help='write the samples here')
    parser.add_argument('--png', type=Path, help='write the figure here')
    return parser


def sample_series(disturbance: ComposedDisturbance, steps: int, dt_s: float,
                  state: DisturbanceInput) -> tuple[np.ndarray, np.ndarray]:
    """Each model's samples at t_s = k dt_s, k < ``steps``, for a vehicle held at ``state``.

    Returns:
        (time (steps,) s, samples (steps, models, 3) in each model's channel's unit).
    """
    t_s = np.arange(steps) * dt_s
    values = np.empty((steps, len(disturbance.models), 3))
    for k in range(steps):
        values[k] = disturbance.sample_each(float(t_s[k]), state)
    return t_s, values


def csv_header(disturbance: ComposedDisturbance) -> list[str]:
    """The CSV's columns: step, t_s, then ``<name>.<channel>_<axis>_<unit>`` per model."""
    columns = ['step', 't_s']
    for name, channel in zip(disturbance.names, disturbance.channels):
        unit = UNITS[channel][0]
        columns += [f'{name}.{channel}_{axis}_{unit}' for axis in 'xyz']
    return columns


def _write_csv(path: Path, disturbance: ComposedDisturbance, t_s: np.ndarray,
               values: np.ndarray) -> None:
    table = np.column_stack([np.arange(len(t_s)), t_s, values.reshape(len(t_s), -1)])
    fmt = ['%d', '%.6f'] + ['%.9g'] * (table.shape[1] - 2)
    np.savetxt(path, table, delimiter=',', fmt=fmt, header=','.join(csv_header(disturbance)),
               comments='')


def _write_png(path: Path, disturbance: ComposedDisturbance, values: np.ndarray,
               title: str) -> None:
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    count = len(disturbance.models)
    cols = 1 if count == 1 else 2
    rows = math.ceil(count / cols)
    fig, axes = plt.subplots(rows, cols, figsize=(6.0 * cols, 2.8 * rows), squeeze=False)
    steps = np.arange(values.shape[0])
    for i, (name, channel) in enumerate(zip(disturbance.names, disturbance.channels)):
        ax = axes[i // cols][i % cols]
        series = values[:, i, :]
        shown = [a for a in range(3) if np.any(series[:, a] != 0.0)] or [0]
        for a in shown:
            ax.plot(steps, series[:, a], linewidth=0.9, label='xyz'[a])
        ax.set_title(f'{name} ({channel})')
        ax.set_xlabel('simulation step')
        ax.set_ylabel(UNITS[channel][1])
        ax.grid(True, alpha=0.3)
        ax.legend(loc='best', fontsize='small', ncol=len(shown), framealpha=0.6)
    for j in range(count, rows * cols):
        axes[j // cols][j % cols].set_visible(False)
    fig.suptitle(title)
    fig.tight_layout()
    fig.savefig(path, dpi=110, format='png')
    plt.close(fig)


def _temp_beside(path: Path) -> Path:
    require(path.parent.is_dir(), 'output', str(path), 'a file in an existing directory')
    fd, name = tempfile.mkstemp(prefix=f'.{path.name}.', suffix='.tmp', dir=path.parent)
    os.close(fd)
    # mkstemp creates 0600; the output should get the mode a plain open() would give it.
    umask = os.umask(0)
    os.umask(umask)
    os.chmod(name, 0o666 & ~umask)
    return Path(name)


def _triple(values: Sequence[float]) -> str:
    return '(' + ', '.join(f'{v:g}' for v in values) + ')'


def run(args: argparse.Namespace) -> list[str]:
    """Sample the models and write the outputs (all of them or none).

    Args:
        args: :func:`build_parser`'s namespace.

    Returns:
        The lines to print: the files written, or per model and axis the statistics.

    Raises:
        ConfigError: A bad argument or parameter (one line).
        OSError: An output that cannot be written.
    """
    require_positive('duration', args.duration)
    require_positive('dt', args.dt)
    require(args.episode >= 0, 'episode', args.episode, 'an integer >= 0')
    params = load_ros_yaml(args.config, NODE_NAME) if args.config else {}
    if args.model is None and not args.config:
        args.model = list(MODEL_NAMES)
    config, spec = parse_ros_parameters(params, args.model)
    require(bool(spec), 'model', spec, 'at least one model')
    disturbance = build_disturbance(spec, args.dt)
    seed = config.seed if args.seed is None else args.seed
    disturbance.reset(episode_seed(seed, args.episode))
    state = DisturbanceInput(np.asarray(args.position, dtype=float),
                             np.asarray(args.velocity, dtype=float))
    steps = max(1, int(round(args.duration / args.dt)))
    t_s, values = sample_series(disturbance, steps, args.dt, state)
    title = (f'{steps} steps of {args.dt:.4g} s, seed {seed}, episode {args.episode}; vehicle '
             f'at {_triple(args.position)} m, velocity {_triple(args.velocity)} m/s')
    outputs = [(path, write) for path, write in (
        (args.csv, lambda temp: _write_csv(temp, disturbance, t_s, values)),
        (args.png, lambda temp: _write_png(temp, disturbance, values, title))) if path]
    _write_all(outputs)
    return [f'wrote {path}' for path, _ in outputs] or _statistics(disturbance, values)


def _write_all(outputs: list[tuple[Path, Callable[[Path], None]]]) -> None:
    """Each (path, writer) writes to a temporary beside its path, and the temporaries are
    renamed last, so a failure never leaves a half-written or partial set of outputs."""
    temps: list[Path] = []
    try:
        for path, _ in outputs:
            temps.append(_temp_beside(path))
        for (_, write), temp in zip(outputs, temps):
            write(temp)
        for (path, _), temp in zip(outputs, temps):
            os.replace(temp, path)
    finally:
        for temp in temps:
            temp.unlink(missing_ok=True)


def _statistics(disturbance: ComposedDisturbance, values: np.ndarray) -> list[str]:
    """A table of mean, std, min and max per model and axis."""
    lines = [f'{"model":<16} {"channel":<8} {"axis":<4} {"mean":>10} {"std":>10} '
             f'{"min":>10} {"max":>10}']
    for i, (name, channel) in enumerate(zip(disturbance.names, disturbance.channels)):
        for a, axis in enumerate('xyz'):
            s = values[:, i, a]
            lines.append(f'{name:<16} {channel:<8} {axis:<4} {s.mean():>10.4g} '
                         f'{s.std():>10.4g} {s.min():>10.4g} {s.max():>10.4g}')
    return lines


def main(argv: Sequence[str] | None = None, prog: str = 'quad-rl disturbances') -> int:
    """Run the command on ``argv`` (default: sys.argv); returns the exit status, 2 with one
    line on stderr for a bad argument."""
    parser = build_parser(prog)
    args = parser.parse_args(list(sys.argv[1:] if argv is None else argv))
    try:
        lines = run(args)
    except (ConfigError, OSError) as exc:
        message = str(exc).splitlines()[0] if str(exc) else type(exc).__name__
        print(f'{prog}: error: {message}', file=sys.stderr)
        return 2
    for line in lines:
        print(line)
    return 0


if __name__ == '__main__':
    sys.exit(main(prog='python -m quad_rl.disturbances.cli'))
