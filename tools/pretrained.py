#!/usr/bin/env python3
"""Make a shipped pretrained policy (quad_rl/assets/policies/NAME.onnx, .json, .md) from the
training run(s) of its recipe: export the last run's final policy as ONNX, check it against
SB3, fly it in process on the 20 evaluation starts and under the robustness table (beside the
PID), and write its model card from what it measured.

    python tools/pretrained.py hover runs/hover/RUN --commit HASH
    python tools/pretrained.py robust runs/robust1/RUN runs/robust2/RUN runs/robust3/RUN \\
        --commit HASH

The runs are the recipe's stages in order (one for a single-stage recipe); each one's
evals.csv gives its training time. ``--commit`` is the commit the runs were trained on.
"""

from __future__ import annotations

import argparse
import csv
import json
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
sys.path.insert(0, str(ROOT))

from quad_rl.files import write_atomically  # noqa: E402
from quad_rl.learning.export import (export_onnx, onnx_deviation,  # noqa: E402
                                     recorded_observations)
from quad_rl.learning.pretrained import POLICIES, policy_onnx  # noqa: E402
from quad_rl.learning.robustness import (CONDITIONS, FIRST_SEED, fly_table,  # noqa: E402
                                         onnx_flyer, pid_flyer, still_air_summary)
from quad_rl.learning.train_config import load_train_config  # noqa: E402


# How each policy's runs are trained (in process: the graph trains the same, bit for bit).
RECIPES = {
    'hover': ['quad-rl train --config config/train_hover.yaml --graph in-process '
              '--out runs/hover'],
    'robust': [
        'quad-rl train --config config/train_robust.yaml --graph in-process --out runs/robust1',
        'quad-rl train --config config/train_robust_randomized.yaml --graph in-process '
        '--init-from runs/robust1/RUN --out runs/robust2',
        'quad-rl train --config config/train_robust_randomized.yaml --graph in-process '
        '--init-from runs/robust2/RUN --out runs/robust3'],
}


def stage_row(run: Path) -> dict:
    """Recipe, steps and training seconds of one stage (its last evaluation row)."""
    cfg = load_train_config(run / 'config.yaml')
    with open(run / 'evals.csv') as f:
        last = list(csv.DictReader(f))[-1]
    return {'run': run.name, 'steps': int(last['timesteps']),
            'train_wall_s': float(last['train_wall_s']), 'cfg': cfg}


def training_line(stages: list[dict]) -> str:
    """Steps and training seconds of each stage, and in all."""
    def one(s: dict) -> str:
        return f'`{s["run"]}`, {s["steps"]} steps in {s["train_wall_s"]:.0f} s'
    if len(stages) == 1:
        return one(stages[0])
    return ('; '.join(f'stage {i + 1} {one(s)}' for i, s in enumerate(stages))
            + f'; {sum(s["steps"] for s in stages)} steps in '
            f'{sum(s["train_wall_s"] for s in stages):.0f} s in all')


def robustness_lines(onnx: Path, seeds: int) -> list[str]:
    """The robustness table's rows for this policy and the PID (same starts)."""
    flyer, cfg = onnx_flyer(onnx, 'policy')
    rows = fly_table([flyer, pid_flyer(cfg)], range(FIRST_SEED, FIRST_SEED + seeds),
                     progress=True)
    cell = {(r['policy'], r['condition']): r for r in rows}
    closer = sum(cell[('policy', c)]['distance_m'] < cell[('pid', c)]['distance_m']
                 for c, _ in CONDITIONS)
    crashes = {p: sum(cell[(p, c)]['crashes'] for c, _ in CONDITIONS) for p in ('policy', 'pid')}
    total = seeds * len(CONDITIONS)
    lines = [f'`quad-rl robustness` ({seeds} starts per condition from seed {FIRST_SEED}, '
             f'{len(CONDITIONS)} conditions): a lower mean distance than the cascaded PID '
             f'under {closer} of {len(CONDITIONS)} conditions (means only, no test: one '
             f'training seed); crashed starts {crashes["policy"]}/{total} '
             f'(PID {crashes["pid"]}/{total}).', '',
             '| condition | this policy [m] | crashes | PID [m] | crashes |',
             '|---|---:|---:|---:|---:|']
    for c, _ in CONDITIONS:
        a, b = cell[('policy', c)], cell[('pid', c)]
        lines.append(f'| {c} | {a["distance_m"]:.3f} | {a["crashes"]}/{a["episodes"]} | '
                     f'{b["distance_m"]:.3f} | {b["crashes"]}/{b["episodes"]} |')
    return lines


def main(argv=None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('name', choices=sorted(POLICIES))
    parser.add_argument('runs', nargs='+', type=Path, help='the recipe\'s stage runs, in order')
    parser.add_argument('--commit', required=True, help='the commit the runs trained on')
    parser.add_argument('--seeds', type=int, default=20, help='robustness starts per condition')
    args = parser.parse_args(argv)
    onnx = policy_onnx(args.name)
    stages = [stage_row(run) for run in args.runs]
    last = args.runs[-1]
    export_onnx(last, onnx)
    sidecar = onnx.with_suffix('.json')
    meta = json.loads(sidecar.read_text())
    meta['run'] = f'pretrained policy {args.name!r} (model card {onnx.with_suffix(".md").name})'
    write_atomically(sidecar, lambda tmp: Path(tmp).write_text(json.dumps(meta, indent=2)))
    deviation = onnx_deviation(last, onnx, recorded_observations(last, 1000))
    lines = [f'# Model card: `{args.name}`', '',
             f'{POLICIES[args.name]}.', '',
             f'- Flown by `quad-rl fly --policy {args.name}` (ONNX with onnxruntime, no torch '
             f'or SB3); files `{onnx.name}` (observation in, action in [-1, 1] out, the '
             f'normalization folded in) and `{sidecar.name}` (its layout, action meaning, '
             'control rate, task).',
             f'- Trained on commit `{args.commit}`, in process (bit-identical to training over '
             f'the ROS 2 graph on the same machine), seed {stages[0]["cfg"].seed}, on a 2-core '
             'AMD EPYC: ' + training_line(stages) + '.',
             '- Trained by: ' + '; then '.join(f'`{c}`' for c in RECIPES[args.name])
             + f'; made into these files by `python tools/pretrained.py {args.name} RUN ...`.',
             f'- The ONNX actions against SB3\'s on 1000 observations of the policy flying: '
             f'largest difference {deviation:.1e}.', '',
             '## Evaluation', '', still_air_summary(onnx),
             '', '## Robustness', ''] + robustness_lines(onnx, args.seeds) + ['']
    card = onnx.with_suffix('.md')
    write_atomically(card, lambda tmp: Path(tmp).write_text('\n'.join(lines)))
    print(f'wrote {onnx}, {sidecar} and {card}')
    return 0


if __name__ == '__main__':
    sys.exit(main())
