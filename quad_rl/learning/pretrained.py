"""The pretrained policies shipped in the package (``quad_rl/assets/policies/``): for each
name, ``NAME.onnx`` of ``quad-rl export`` with its ``NAME.json`` sidecar and ``NAME.md``, its
model card (recipe, commit, training steps and time, evaluation). ``quad-rl fly --policy NAME``
flies one over the graph; ``tools/pretrained.py`` makes them from training runs."""

from __future__ import annotations

from pathlib import Path

from quad_rl.config import require

POLICIES_DIR = Path(__file__).resolve().parents[1] / 'assets' / 'policies'
# Name -> what it is (--help and the model cards say the same).
POLICIES = {
    'hover': 'PPO, the shipped hover recipe (config/train_hover.yaml)',
    'robust': 'PPO, the robust recipe: config/train_robust.yaml, then '
              'config/train_robust_randomized.yaml twice, each from the stage before',
}


def policy_onnx(name: str) -> Path:
    """The ONNX file of a shipped policy, or ``name`` itself when it is a path to a
    ``.onnx`` file (one of ``quad-rl export``, its sidecar beside it).

    Raises:
        ConfigError: ``name`` is neither a shipped policy nor an ``.onnx`` path.
    """
    if name.endswith('.onnx'):
        return Path(name)
    require(name in POLICIES, 'policy', name,
            f'one of {", ".join(POLICIES)} or a policy.onnx of quad-rl export')
    return POLICIES_DIR / f'{name}.onnx'


def model_card(name: str) -> Path:
    """The model card (Markdown) of a shipped policy."""
    return policy_onnx(name).with_suffix('.md')
