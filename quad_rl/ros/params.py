"""ROS parameters declared from the config dataclasses, so defaults are written once."""

from __future__ import annotations

import dataclasses
import math
from typing import Iterable, TypeVar

from rcl_interfaces.msg import (FloatingPointRange, IntegerRange, ParameterDescriptor,
                                SetParametersResult)
from rclpy.exceptions import InvalidParameterValueException
from rclpy.node import Node

from quad_rl.config import (ConfigError, from_mapping, node_name_matches,
                            read_yaml_mapping)
from quad_rl.disturbances.params import ROS_OWN_PARAMETERS

C = TypeVar('C')
INT64 = 2**63 - 1


class ConfigNode(Node):
    """A node whose parameters are config dataclass fields (:func:`declare_config`). Every
    parameter rcl gives it (parameter files, ``-p``, ``parameter_overrides``) is declared as it
    is made (rclpy's ``automatically_declare_parameters_from_overrides``), so the values given
    and the names no config knows are read through rclpy's public API; ``config_parameters``
    are the names its configs declared."""

    def __init__(self, node_name: str, **kwargs):
        super().__init__(node_name, automatically_declare_parameters_from_overrides=True,
                         **kwargs)
        self.config_parameters: set[str] = set()


def declare_config(node: ConfigNode, cls: type[C], only: Iterable[str] | None = None,
                   read_only: bool = False) -> C:
    """Declare one ROS parameter per dataclass field (or the ``only`` ones), with the field's
    docstring as description, and build the validated config from their values (parameter
    files given with --params-file override the defaults). Raises a one-line ConfigError.
    ``read_only``: values fixed at start; rclpy refuses a later change with a reason."""
    names = set(only) if only is not None else None
    default = cls()
    values = {}
    for f in dataclasses.fields(cls):
        if names is not None and f.name not in names:
            continue
        value = getattr(default, f.name)
        descriptor = ParameterDescriptor(description=f.metadata.get('doc', ''),
                                         dynamic_typing=True, read_only=read_only)
        low, high = f.metadata.get('range', (None, None))
        if isinstance(value, int) and not isinstance(value, bool) and 'range' in f.metadata:
            descriptor.integer_range = [IntegerRange(
                from_value=-INT64 - 1 if low is None else low,
                to_value=INT64 if high is None else high, step=0)]
        elif isinstance(value, float) and 'range' in f.metadata:
            descriptor.floating_point_range = [FloatingPointRange(
                from_value=-math.inf if low is None else low,
                to_value=math.inf if high is None else high, step=0.0)]
        given = None
        if f.name not in node.config_parameters and node.has_parameter(f.name):
            # Given to the node: declared as the node was made, without a descriptor.
            given = _plain(node.get_parameter(f.name).value)
            node.undeclare_parameter(f.name)
        node.config_parameters.add(f.name)
        try:  # with its descriptor now, taking the value given again
            param = node.declare_parameter(f.name, value, descriptor)
        except InvalidParameterValueException:  # a given value outside the range
            from_mapping(cls, {f.name: given}, where=node.get_name())  # says why, one line
            raise ConfigError(f'{f.name}={given!r} is invalid: expected a value in '
                              f'[{low}, {high}]') from None
        values[f.name] = _plain(param.value)
    return from_mapping(cls, values, where=node.get_name())


def reject_unknown_parameters(node: ConfigNode) -> None:
    """A parameter given to the node (parameter file, ``-p`` or ``parameter_overrides``) that
    none of its configs declared is a one-line ConfigError: rclpy would silently ignore it, so
    a typo (``mas_kg:=0.03``) would fly the default. Call it after the node's last
    declare_config."""
    known = node.config_parameters
    for name, param in sorted(node.get_parameters_by_prefix('').items()):
        if name in known or name.partition('.')[0] in ROS_OWN_PARAMETERS:
            continue
        raise ConfigError(f'{node.get_name()}.{name} is not a known parameter (given '
                          f'{_plain(param.value)!r}): expected one of '
                          f'{", ".join(sorted(known - set(ROS_OWN_PARAMETERS)))}')


def runtime_parameters(node: Node, classes: Iterable[type], apply) -> None:
    """Accept a change of parameters of ``classes`` (over ``set_parameters``, as ``ros2 param
    set`` calls it) only if every config it touches stays valid, and refuse it otherwise with
    the one-line reason; once rclpy has stored an accepted change, ``apply`` gets ``{class:
    new config}`` of the touched ones (a post-set callback: the check changes nothing). The
    configs are built from the node's current values, so changes accepted earlier but not yet
    applied are kept. Parameters declared ``read_only`` never get here: rclpy refuses them."""
    classes = tuple(classes)

    def configs(params) -> dict:
        """{class: config} of the classes ``params`` touch, each from the node's values with
        ``params`` over them; a ConfigError for one that would not be valid."""
        given = {param.name: _plain(param.value) for param in params}
        out = {}
        for cls in classes:
            names = [f.name for f in dataclasses.fields(cls) if node.has_parameter(f.name)]
            if given.keys() & set(names):
                values = {name: given[name] if name in given
                          else _plain(node.get_parameter(name).value) for name in names}
                out[cls] = from_mapping(cls, values, where=node.get_name())
        return out

    def check(params) -> SetParametersResult:
        try:
            configs(params)
        except ConfigError as exc:
            return SetParametersResult(successful=False, reason=str(exc))
        return SetParametersResult(successful=True)

    def applied(params) -> None:
        changed = configs(params)
        if changed:
            apply(changed)
    node.add_on_set_parameters_callback(check)
    node.add_post_set_parameters_callback(applied)


def warn_unmatched_sections(node: Node, argv: list[str]) -> None:
    """A warning for a ``--params-file`` with sections named after this node none of which
    rcl applies to it: ``simulator:`` is ``/simulator`` only, so under a namespace the file
    would be ignored without a word. (A file with a section for each namespace is fine: one
    of them applies. Files rcl cannot read never get here: rcl refuses them.)"""
    full = node.get_fully_qualified_name()
    files = [argv[i + 1] for i, arg in enumerate(argv[:-1]) if arg == '--params-file']
    for path in files:
        try:
            keys = [str(key) for key in read_yaml_mapping(path, 'parameter file')]
        except ConfigError:
            continue
        named = [key for key in keys if key.rstrip('/').rpartition('/')[2] == node.get_name()]
        if named and not any(node_name_matches(key, full) for key in keys):
            node.get_logger().warning(
                f'{path}: section {named[0]!r} does not apply to {full} (rcl matches full node '
                f'names): name it /**/{node.get_name()} to reach every namespace')


def _plain(value):
    """rclpy returns arrays as array.array; the configs want lists."""
    if value is not None and not isinstance(value, (bool, int, float, str, list)):
        return list(value)
    return value
