#!/usr/bin/env python3
"""The scalars quad-rl train writes to TensorBoard for a run, exported as one figure (the
README's): the evaluations during training, the training episodes, and for the attention
reward modes each evaluator's weight and their entropy.

    python tools/tensorboard_figure.py RUN --png docs/tensorboard.png
"""

from __future__ import annotations

import argparse
from pathlib import Path

PANELS = (
    ('eval/mean_distance_last_5s_m', 'evaluation: mean distance, last 5 s [m]', True),
    ('eval/crash_rate', 'evaluation: crash rate', False),
    ('eval/mean_rotor_rpm', 'evaluation: mean rotor speed [rpm]', False),
    ('episode/final_distance_m', 'training episodes: final distance [m]', True),
    ('episode/length', 'training episodes: length [steps]', False),
    ('rollout/ep_rew_mean', 'training episodes: reward return (SB3)', False),
)


def main() -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('run', help='run folder of quad-rl train (its tb/ is read)')
    parser.add_argument('--png', required=True, help='figure to write')
    args = parser.parse_args()
    import matplotlib
    matplotlib.use('Agg')
    import matplotlib.pyplot as plt
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    logs = sorted((Path(args.run) / 'tb').iterdir())
    if not logs:
        raise SystemExit(f'tensorboard_figure: error: {args.run}/tb holds no run')
    tb = EventAccumulator(str(logs[-1]), size_guidance={'scalars': 0}).Reload()
    tags = set(tb.Tags()['scalars'])
    panels = [p for p in PANELS if p[0] in tags]
    weights = sorted(t for t in tags if t.startswith('reward/weight_') and t[-1].isdigit())
    rows = (len(panels) + bool(weights) * 2 + 2) // 3
    fig, axes = plt.subplots(rows, 3, figsize=(12, 3 * rows), constrained_layout=True,
                             squeeze=False)
    flat = list(axes.ravel())
    for (tag, title, log), ax in zip(panels, flat):
        events = tb.Scalars(tag)
        ax.plot([e.step for e in events], [e.value for e in events], '.-', ms=3, lw=1)
        ax.set_title(f'{title}\n{tag}', fontsize=9)
        if log:
            ax.set_yscale('log')
    rest = flat[len(panels):]
    if weights:
        for tag in weights:
            events = tb.Scalars(tag)
            rest[0].plot([e.step for e in events], [e.value for e in events], lw=1,
                         label=tag.split('/')[1])
        rest[0].set_title('attention: mean weight per evaluator\nreward/weight_i', fontsize=9)
        rest[0].legend(fontsize=7)
        events = tb.Scalars('reward/weight_entropy')
        rest[1].plot([e.step for e in events], [e.value for e in events], lw=1)
        rest[1].set_title('attention: weight entropy [nats]\nreward/weight_entropy', fontsize=9)
        rest = rest[2:]
    for ax in flat:
        ax.set_xlabel('training steps', fontsize=8)
        ax.grid(alpha=0.3)
    for ax in rest:
        ax.remove()
    fig.suptitle(f'TensorBoard scalars of {Path(args.run).name}', fontsize=10)
    fig.savefig(args.png, dpi=100)
    print(f'wrote {args.png}: {len(panels) + len(weights) + bool(weights)} scalars')
    return 0


if __name__ == '__main__':
    raise SystemExit(main())
