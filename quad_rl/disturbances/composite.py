"""The models by name, their sum (force and wind channels apart) and their seeding, and the
factories that build them from parameter mappings."""

from __future__ import annotations

from typing import Any, Mapping, Sequence

import numpy as np

from quad_rl.config import ConfigError, from_mapping, require, require_positive
from quad_rl.disturbances.base import (CHANNELS, DEFAULT_DT_S, HOVER_INPUT, DisturbanceInput,
                                       DisturbanceModel, require_seed)
from quad_rl.disturbances.periodic import SineDisturbance, SquareDisturbance
from quad_rl.disturbances.stochastic import GaussianNoiseDisturbance, RandomStepDisturbance
from quad_rl.disturbances.turbulence import DrydenTurbulence
from quad_rl.disturbances.wind import ArmaWind


MODELS: dict[str, type[DisturbanceModel]] = {
    m.model_name: m for m in (SineDisturbance, SquareDisturbance, RandomStepDisturbance,
                              GaussianNoiseDisturbance, DrydenTurbulence, ArmaWind)}
MODEL_NAMES = tuple(MODELS)


class ComposedDisturbance:
    """A sum of models, force and wind channels kept apart.

    Args:
        models: The models, each stepped once per ``step``.
        names: One label per model (default: their model names).

    Raises:
        ConfigError: Not one name per model, or a model of an unknown channel.
    """

    def __init__(self, models: Sequence[DisturbanceModel],
                 names: Sequence[str] | None = None) -> None:
        self.models = list(models)
        self.names = list(names) if names is not None else [m.model_name for m in self.models]
        require(len(self.names) == len(self.models), 'names', self.names,
                f'{len(self.models)} names, one per model')
        self.channels = [m.channel for m in self.models]
        for name, channel in zip(self.names, self.channels):
            require(channel in CHANNELS, f'{name}.channel', channel, f'one of {CHANNELS}')

    def reset(self, seed: int) -> None:
        """Seed every component with its own SeedSequence child of ``seed``."""
        require_seed(seed)
        children = np.random.SeedSequence(int(seed)).spawn(len(self.models))
        for model, child in zip(self.models, children):
            model.reset(int(child.generate_state(1, np.uint64)[0] >> np.uint64(1)))

    def sample_each(self, t_s: float, state: DisturbanceInput = HOVER_INPUT
                    ) -> list[np.ndarray]:
        """Each model's (3,) sample for this step, in model order (advances every model)."""
        return [m.sample(t_s, state) for m in self.models]

    def step(self, t_s: float, state: DisturbanceInput = HOVER_INPUT
             ) -> tuple[np.ndarray, np.ndarray]:
        """The totals of this step (advances every model).

        Args:
            t_s: Time since the last ``reset`` (s).
            state: The vehicle's position and velocity, world frame.

        Returns:
            (total force (3,) N, total wind (3,) m/s), world frame.
        """
        return self.totals(self.sample_each(t_s, state))

    def totals(self, samples: Sequence[np.ndarray]) -> tuple[np.ndarray, np.ndarray]:
        """(force (3,) N, wind (3,) m/s): ``samples`` (one per model, as ``sample_each``
        returns them) summed per channel."""
        force_n = np.zeros(3)
        wind_mps = np.zeros(3)
        for channel, value in zip(self.channels, samples):
            if channel == 'force':
                force_n += value
            else:
                wind_mps += value
        return force_n, wind_mps


def build_model(model: str, params: Mapping[str, Any] | None = None,
                dt_s: float = DEFAULT_DT_S, name: str | None = None) -> DisturbanceModel:
    """One model from its name and parameters.

    Args:
        model: A key of ``MODELS``.
        params: Fields of its config class (missing ones keep their defaults).
        dt_s: The control period (s).
        name: The instance's label in error messages (default: ``model``).

    Returns:
        The model, reset with seed 0.

    Raises:
        ConfigError: One line naming ``<name>.<parameter>`` (or ``model``).
    """
    name = name or model
    require(isinstance(model, str) and model in MODELS, f'{name}.model' if name != model
            else 'model', model, f'one of {", ".join(MODEL_NAMES)}')
    cls = MODELS[model]
    try:
        return cls(from_mapping(cls.config_class, dict(params or {})), dt_s)
    except ConfigError as exc:
        raise ConfigError(f'{name}.{exc}') from None


def build_disturbance(spec: Sequence[Mapping[str, Any]] | Mapping[str, Any],
                      dt_s: float = DEFAULT_DT_S) -> ComposedDisturbance:
    """Models summed from their specs.

    Args:
        spec: ``{'model': 'sine', ...params}`` mappings (or one), each with an optional
            ``name`` key labelling the instance; duplicate names get a ``_2``, ``_3``...
            suffix.
        dt_s: The control period (s).

    Returns:
        The composition; ``reset(seed)`` it at each episode.

    Raises:
        ConfigError: One line naming the bad entry or ``<name>.<parameter>``.
    """
    require_positive('dt_s', dt_s)
    entries = [spec] if isinstance(spec, Mapping) else list(spec)
    models, names = [], []
    for entry in entries:
        require(isinstance(entry, Mapping), 'spec', entry,
                "a mapping like {'model': 'sine', ...parameters}")
        params = dict(entry)
        require('model' in params, 'model', None, f'one of {", ".join(MODEL_NAMES)}')
        model = params.pop('model')
        name = str(params.pop('name', model))
        unique, k = name, 2
        while unique in names:
            unique, k = f'{name}_{k}', k + 1
        models.append(build_model(model, params, dt_s, name))
        names.append(unique)
    return ComposedDisturbance(models, names)
