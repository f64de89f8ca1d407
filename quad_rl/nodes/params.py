"""ROS parameters declared from the config dataclasses, so defaults are written once."""

from __future__ import annotations

import dataclasses
from typing import Iterable, TypeVar

from rcl_interfaces.msg import ParameterDescriptor, SetParametersResult
from rclpy.node import Node

from quad_rl.config import ConfigError, from_mapping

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
