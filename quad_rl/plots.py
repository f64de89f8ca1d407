"""Figures people look at instead of reading numbers."""

from __future__ import annotations

from pathlib import Path

import numpy as np

from quad_rl.files import write_atomically


def plot_flight(trajectory: np.ndarray, target_m, path: Path, title: str) -> None:
    """Position against sim time, one panel per axis, with the target as a dashed line."""
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt

    t = trajectory[:, 0] - trajectory[0, 0]
    fig, axes = plt.subplots(3, 1, sharex=True, figsize=(7, 6), constrained_layout=True)
    for i, (ax, name) in enumerate(zip(axes, 'xyz')):
        ax.plot(t, trajectory[:, 1 + i], label=f'{name} (flown)')
        ax.axhline(target_m[i], color='k', ls='--', lw=1, label=f'{name} target')
        ax.set_ylabel(f'{name} [m]')
        ax.legend(loc='lower right', fontsize=8)
        ax.grid(alpha=0.3)
    axes[-1].set_xlabel('sim time [s]')
    axes[0].set_title(title)
    write_atomically(path, lambda tmp: fig.savefig(tmp, dpi=110))
    plt.close(fig)
