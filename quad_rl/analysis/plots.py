"""Figures people look at instead of reading numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from quad_rl.files import write_atomically


def plot_flight(trajectory: np.ndarray, target_m, path: Path, title: str) -> None:
    """Position against sim time, one panel per axis, with the target as a dashed line; rows
    of (sim time, x, y, z), or of a fleet (sim time, then x, y, z of each vehicle): a line per
    vehicle."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = trajectory[:, 0] - trajectory[0, 0]
    vehicles = (trajectory.shape[1] - 1) // 3
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6), constrained_layout=True)
    for i, (ax, name) in enumerate(zip(axes, 'xyz')):
        for v in range(vehicles):
            ax.plot(t, trajectory[:, 1 + 3 * v + i], lw=1 if vehicles > 1 else 1.5,
                    label=f'{name} (flown)' if vehicles == 1 else f'quad_{v}')
        ax.axhline(target_m[i], color='k', ls='--', lw=1, label=f'{name} target')
        ax.set_ylabel(f'{name} [m]')
        ax.legend(loc='lower right', fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('sim time [s]')
    axes[0].set_title(title)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)


def plot_evaluations(evals: np.ndarray, path: Path, title: str) -> None:
    """The evaluations during a training run (evals.csv): mean distance to target over the
    last 5 s against training steps and against training wall-clock, crashes marked."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    fig, axes = plt.subplots(1, 2, sharey=True, figsize=(9, 3.6), constrained_layout=True)
    crashed = evals['crashes'] > 0
    for ax, x, label in ((axes[0], evals['timesteps'], 'training steps'),
                         (axes[1], evals['train_wall_s'], 'training wall-clock [s]')):
        ax.plot(x, evals['mean_distance_last_5s_m'], 'o-', ms=3, label='no crash')
        ax.plot(x[crashed], evals['mean_distance_last_5s_m'][crashed], 'x', color='tab:red',
                label='with crashes')
        ax.axhline(0.05, color='k', ls='--', lw=1)
        ax.set_xlabel(label)
        ax.set_yscale('log')
        ax.grid(alpha=0.3)
    axes[0].set_ylabel('mean distance, last 5 s [m]')
    axes[0].legend(fontsize=8)
    fig.suptitle(title, fontsize=10)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
