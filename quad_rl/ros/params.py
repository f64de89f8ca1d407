"""ROS parameters declared from the config dataclasses, so defaults are written once."""

from __future__ import annotations

import dataclasses
from typing import Iterable, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from quad_rl.config import ConfigError, from_mapping
from quad_rl.disturbance_params import ROS_OWN_PARAMETERS

C = TypeVar('C')


def declare_config(node: Node, cls: type[C], only: Iterable[str] | None = None) -> C:
    """Declare one ROS parameter per dataclass field (or the ``only`` ones), with the field's
    docstring as description, and build the validated config from their values (parameter
    files given with --params-file override the defaults). Raises a one-line ConfigError."""
    names = set(only) if only is not None else None
    default = cls()
    values = {}
    for f in dataclasses.fields(cls):
        if names is not None and f.name not in names:
            continue
        descriptor = ParameterDescriptor(description=f.metadata.get('doc', ''),
                                         dynamic_typing=True)
        param = node.declare_parameter(f.name, getattr(default, f.name), descriptor)
        values[f.name] = _plain(param.value)
    return from_mapping(cls, values, where=node.get_name())


def reject_unknown_parameters(node: Node) -> None:
    """A parameter given to the node (parameter file, ``-p`` or ``parameter_overrides``) that
    it did not declare is a one-line ConfigError: rclpy would silently ignore it, so a typo
    (``mas_kg:=0.03``) would fly the default. Call it after the node's last declaration."""
    declared = set(node._parameters)
    for name, param in node._parameter_overrides.items():
        if name in declared or name.partition('.')[0] in ROS_OWN_PARAMETERS:
            continue
        raise ConfigError(f'{node.get_name()}.{name} is not a known parameter (given '
                          f'{_plain(param.value)!r}): expected one of '
                          f'{", ".join(sorted(declared - set(ROS_OWN_PARAMETERS)))}')


def validating_callback(node: Node, cls: type, current: object):
    """A set-parameters callback that accepts a change only if the whole config stays valid;
    the accepted config is handed to ``node.on_config_change`` if the node defines it."""
    def callback(params) -> SetParametersResult:
        values = {f.name: getattr(current(), f.name) for f in dataclasses.fields(cls)
                  if node.has_parameter(f.name)}
        values.update({param.name: _plain(param.value) for param in params
                       if param.name in values})
        try:
            cfg = from_mapping(cls, values, where=node.get_name())
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        handler = getattr(node, 'on_config_change', None)
        if handler is not None:
            handler(cfg)
        return SetParametersResult(successful=True)
    return callback


def _plain(value):
    """rclpy returns arrays as array.array; the configs want lists."""
    if value is not None and not isinstance(value, (bool, int, float, str, list)):
        return list(value)
    return value
