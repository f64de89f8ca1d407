"""The disturbance node's parameters in their ROS form (config/disturbance.yaml: nested
sections or dotted names, as ``ros__parameters`` holds them), parsed into the model spec that
:func:`quad_rl.disturbances.build_disturbance` takes. ROS-free: the training config, the
sampling CLI and the node read the same form."""

from __future__ import annotations

import dataclasses
from typing import Any, Mapping, Sequence

from quad_rl.config import field, from_mapping, require
from quad_rl.disturbances import MODEL_NAMES, MODELS, build_model

NODE_NAME = 'disturbance'
# Parameters every node may carry, not disturbance parameters: rclpy's own, and
# complaint_period_s, which every node of the project declares (quad_rl.ros.runtime).
ROS_OWN_PARAMETERS = ('use_sim_time', 'start_type_description_service', 'qos_overrides',
                      'complaint_period_s')


@dataclasses.dataclass
class DisturbanceConfig:
    models: list[str] = field(['dryden'], 'model instances to sum: model names or names of '
                                          'sections whose `model` key names the model')
    seed: int = field(0, 'run seed; episode k is seeded with episode_seed(seed, k)')

    def validate(self) -> None:
        require(isinstance(self.models, list) and all(isinstance(m, str) for m in self.models),
                'models', self.models, 'a list of model instance names')
        require(isinstance(self.seed, int) and self.seed >= 0, 'seed', self.seed,
                'an integer >= 0')


def _nest(params: Mapping[str, Any], where: str = '') -> dict[str, Any]:
    """Dotted ROS names ('sine.amplitude_n') to nested mappings; ``where`` is the dotted name
    of the section ``params`` are in (for errors)."""
    nested: dict[str, Any] = {}
    for key, value in params.items():
        if value is None:
            # rclpy reports a parameter file's empty list as unset: keep the default.
            continue
        head, _, rest = str(key).partition('.')
        if rest or isinstance(value, Mapping):
            section = nested.setdefault(head, {})
            require(isinstance(section, dict), where + head, section, 'a parameter section')
            section.update(_nest({rest: value} if rest else value, f'{where}{head}.'))
        else:
            nested[head] = value
    return nested


def parse_ros_parameters(params: Mapping[str, Any], models: Sequence[str] | None = None
                         ) -> tuple[DisturbanceConfig, list[dict[str, Any]]]:
    """The node config and the models' spec from ``ros__parameters``.

    An instance name is a model name or a section with a ``model`` key; a section named after
    a model overrides its defaults. Sections that are not sampled are checked too.

    Args:
        params: ``ros__parameters`` content, nested sections or dotted keys (the ROS-own
            parameters such as ``use_sim_time`` are ignored).
        models: Instance names that override the parameter ``models``.

    Returns:
        (node config, the spec :func:`quad_rl.disturbances.build_disturbance` takes).

    Raises:
        ConfigError: One line naming the bad parameter.
    """
    nested = _nest({k: v for k, v in params.items()
                    if str(k).partition('.')[0] not in ROS_OWN_PARAMETERS})
    top_fields = {f.name for f in dataclasses.fields(DisturbanceConfig)}
    sections = {k: v for k, v in nested.items() if k not in top_fields}
    for key, value in sections.items():
        require(isinstance(value, dict), key, value,
                f'a parameter section or one of {", ".join(sorted(top_fields))}')
    config = from_mapping(DisturbanceConfig, {k: v for k, v in nested.items()
                                              if k in top_fields})
    spec = []
    for name in (config.models if models is None else models):
        section = dict(sections.get(name, {}))
        model = section.pop('model', name)
        require(isinstance(model, str) and model in MODELS,
                f'{name}.model' if name in sections else 'model', model,
                f'one of {", ".join(MODEL_NAMES)}')
        spec.append({'model': model, 'name': name, **section})
    # A section that is not sampled is still checked: a typo in it is an error now, not when
    # the section is first selected.
    for name in set(sections) - {entry['name'] for entry in spec}:
        section = dict(sections[name])
        model = section.pop('model', name)
        require(isinstance(model, str) and model in MODELS, f'{name}.model', model,
                f'one of {", ".join(MODEL_NAMES)} (a section named otherwise needs a model key)')
        build_model(model, section, name=name)
    return config, spec


def default_ros_parameters() -> dict[str, Any]:
    """Every default as ``ros__parameters`` content (what config/disturbance.yaml holds).

    Empty-list defaults are left out: ROS 2 parameter files read ``[]`` as unset."""
    out: dict[str, Any] = dataclasses.asdict(DisturbanceConfig())
    for name, cls in MODELS.items():
        out[name] = {k: v for k, v in dataclasses.asdict(cls.config_class()).items()
                     if v != []}
    return out


def flatten_parameters(params: Mapping[str, Any], prefix: str = '') -> dict[str, Any]:
    """Nested ``ros__parameters`` to dotted ROS names.

    Args:
        params: Nested mappings.
        prefix: Prepended to every name (``'sine.'`` within the section ``sine``).

    Returns:
        ``{'sine.amplitude_n': 0.05, ...}``.
    """
    flat: dict[str, Any] = {}
    for key, value in params.items():
        if isinstance(value, Mapping):
            flat.update(flatten_parameters(value, f'{prefix}{key}.'))
        else:
            flat[f'{prefix}{key}'] = value
    return flat
