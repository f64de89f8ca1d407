"""Configuration dataclasses: the one source of defaults for the core, the nodes and the CLI.

Every field carries its unit in its name or docstring. Nodes declare their ROS parameters from
these dataclasses (see ``quad_rl.ros.params``); YAML files under ``config/`` use the ROS
``node_name: ros__parameters:`` form and only override these defaults.
"""

from __future__ import annotations

import copy
import dataclasses
import math
import re
import sys
from pathlib import Path
from typing import Any, Mapping, TypeVar

import numpy as np
import yaml


# What str.splitlines breaks a line at, and how a message writes it instead.
_LINE_BREAKS = str.maketrans({c: repr(c)[1:-1] for c in
                              '\n\r\x0b\x0c\x1c\x1d\x1e\x85\u2028\u2029'})


FIRST_EVAL_SEED = 10000
EVAL_SEEDS = range(FIRST_EVAL_SEED, FIRST_EVAL_SEED + 20)
"""The held-out evaluation starts: evaluation during training, ``quad-rl eval`` and every
study report on them; nothing is tuned on them (quad_rl.experiments.tuning)."""


class ConfigError(ValueError):
    """A bad configuration value; its message is one line naming the field, the value and the
    expected range. A line break in it (a key of a file, which is not repr'd) is escaped."""

    def __init__(self, message: object = '') -> None:
        super().__init__(str(message).translate(_LINE_BREAKS))


def first_line(exc: BaseException) -> str:
    """The first line of an exception's message ('' when it has none), for a one-line error
    that wraps an error of a library."""
    return (str(exc).strip().splitlines() or [''])[0]


def field(default: Any, doc: str, low: float | None = None, high: float | None = None,
          **kwargs: Any) -> Any:
    """A dataclass field with a description and, for a number, the inclusive range its
    ``validate()`` holds it to (``low``/``high``), both for the ROS parameter descriptors
    (``ros2 param describe``) and --help. ``validate()`` stays the check and the message."""
    metadata = {'doc': doc}
    if low is not None or high is not None:
        metadata['range'] = (low, high)
    if isinstance(default, (list, dict)):
        return dataclasses.field(default_factory=lambda: type(default)(default),
                                 metadata=metadata, **kwargs)
    return dataclasses.field(default=default, metadata=metadata, **kwargs)


def doc_of(cls: type, name: str) -> str:
    """The docstring of one dataclass field."""
    return next(f.metadata.get('doc', '') for f in dataclasses.fields(cls) if f.name == name)


def require(ok: bool, name: str, value: Any, expected: str) -> None:
    """Raise a one-line ConfigError unless ``ok``."""
    if not ok:
        raise ConfigError(f'{name}={value!r} is invalid: expected {expected}')


def _finite(value: Any) -> bool:
    try:
        return isinstance(value, (int, float)) and not isinstance(value, bool) and \
            math.isfinite(value)
    except OverflowError:  # an int no float holds
        return False


def require_finite(name: str, value: Any) -> None:
    values = value if isinstance(value, (list, tuple)) else [value]
    require(all(_finite(v) for v in values), name, value, 'finite number(s)')


def require_int(name: str, value: Any, low: int, high: int) -> None:
    require(isinstance(value, int) and not isinstance(value, bool) and low <= value <= high,
            name, value, f'an integer in [{low}, {high}]')


def require_positive(name: str, value: float) -> None:
    require_finite(name, value)
    require(value > 0, name, value, 'a value > 0')


def require_non_negative(name: str, value: float) -> None:
    require_finite(name, value)
    require(value >= 0, name, value, 'a value >= 0')


def require_vector(name: str, value: Any, length: int) -> None:
    require(isinstance(value, (list, tuple)) and len(value) == length, name, value,
            f'a list of {length} numbers')
    require_finite(name, list(value))


C = TypeVar('C')


def from_mapping(cls: type[C], values: Mapping[str, Any], where: str = '') -> C:
    """Build a config dataclass from a mapping, rejecting unknown keys and wrong types, then
    running the class's ``validate()``."""
    require(isinstance(values, Mapping), where or cls.__name__, values, 'a mapping')
    fields = {f.name: f for f in dataclasses.fields(cls)}
    prefix = f'{where}.' if where else ''
    kwargs = {}
    for key, value in values.items():
        if key not in fields:
            raise ConfigError(f'{prefix}{key} is not a known parameter (given {value!r}): '
                              f'expected one of {", ".join(sorted(fields))}')
        default = getattr(cls(), key)
        kwargs[key] = _coerce(f'{prefix}{key}', value, default)
    cfg = cls(**kwargs)
    validate = getattr(cfg, 'validate', None)
    if validate is not None:
        validate()
    return cfg


def _coerce(name: str, value: Any, default: Any) -> Any:
    if isinstance(default, bool):
        require(isinstance(value, bool), name, value, 'true or false')
        return value
    if isinstance(default, int):
        require(isinstance(value, int) and not isinstance(value, bool), name, value, 'an integer')
        # What a ROS parameter holds; a larger one overflows the float arithmetic on it.
        require(-2**63 <= value < 2**63, name, value, 'a 64-bit integer')
        return value
    if isinstance(default, float):
        require(isinstance(value, (int, float)) and not isinstance(value, bool)
                and _fits_float(value), name, value, 'a number')
        return float(value)
    if isinstance(default, str):
        require(isinstance(value, str), name, value, 'a string')
        return value
    if isinstance(default, list):
        require(isinstance(value, (list, tuple)), name, value, 'a list')
        if default and isinstance(default[0], float):
            require(all(isinstance(v, (int, float)) and not isinstance(v, bool)
                        and _fits_float(v) for v in value), name, value, 'a list of numbers')
            return [float(v) for v in value]
        return list(value)
    if isinstance(default, dict):  # a section: its own from_mapping checks its keys
        require(isinstance(value, Mapping), name, value, 'a mapping')
    return value


def _fits_float(value: int | float) -> bool:
    """Whether float(value) works (an int may be too large for a float)."""
    return isinstance(value, float) or abs(value) <= sys.float_info.max


class _RosYamlLoader(yaml.SafeLoader):
    """PyYAML's safe loader, reading numbers as ROS 2's parameter parser does: YAML 1.1 makes
    ``1e9`` and ``1.0e9`` strings (it wants a dot and a signed exponent), rcl reads them as
    doubles, and a user's ``episode_s: 1e9`` must mean the same to the CLI as to a node."""


class _RosYamlDumper(yaml.SafeDumper):
    """PyYAML's safe dumper, quoting the strings that _RosYamlLoader reads as numbers: plain
    ``init_from: 1e5`` would read back as the float 100000.0."""


_ROS_FLOAT = re.compile(r'^[-+]?(?:[0-9][0-9_]*(?:\.[0-9_]*)?|\.[0-9_]+)[eE][-+]?[0-9]+$')
for _cls in (_RosYamlLoader, _RosYamlDumper):
    _cls.add_implicit_resolver('tag:yaml.org,2002:float', _ROS_FLOAT, list('-+0123456789.'))


def dump_yaml(data: Any) -> str:
    """``data`` as YAML that read_yaml_mapping reads back the same (yaml.safe_dump writes a
    string such as '1e5' plain, which rcl and read_yaml_mapping read as a number)."""
    return yaml.dump(data, Dumper=_RosYamlDumper)


def read_ros_value(text: str) -> Any:
    """A ``-p NAME:=VALUE`` value read as YAML the way rcl reads it (``1e9`` a number); text
    that is no YAML stays the text."""
    try:
        return yaml.load(text, Loader=_RosYamlLoader)
    except (yaml.YAMLError, ValueError, RecursionError):  # e.g. an int past int()'s limit
        return text


def read_yaml_mapping(path: str | Path, what: str) -> dict:
    """A YAML file that must hold a mapping (numbers read as rcl reads them); a one-line
    ConfigError if it cannot be read or is not a mapping."""
    path = Path(path)
    try:
        data = yaml.load(path.read_text(), Loader=_RosYamlLoader)
    except (OSError, ValueError, RecursionError, yaml.YAMLError) as exc:
        # ValueError: text that is not UTF-8, an integer past int()'s digit limit;
        # RecursionError: [[[[...]]]] a thousand deep
        raise ConfigError(f'cannot read {what} {path}: {first_line(exc)}') from None
    if data is None:
        return {}
    if not isinstance(data, dict):
        raise ConfigError(f'{what} {path} is invalid: expected a YAML mapping, got a '
                          f'{type(data).__name__}')
    return data


def load_ros_yaml(path: str | Path, node: str) -> dict[str, Any]:
    """The ``ros__parameters`` that a ROS 2 parameter file gives the node ``node``, matched
    as rcl matches them: ``node`` is its full name (``/quad_0/simulator``; a bare name is in
    the root namespace); a section key is a full name in which ``/*`` stands for one
    namespace token and ``/**`` for any number, a key without a leading ``/`` is taken from
    the root; every matching section applies, later ones over earlier ones (``{}`` if
    none). So ``/**/simulator:`` reaches every simulator and ``simulator:`` only
    ``/simulator``."""
    data = read_yaml_mapping(path, 'parameter file')
    full = '/' + node.lstrip('/')
    values: dict[str, Any] = {}
    for key, section in data.items():
        if isinstance(section, dict) and node_name_matches(str(key), full):
            params = section.get('ros__parameters', {})
            if not isinstance(params, dict):
                raise ConfigError(f'parameter file {path}: {key}.ros__parameters is invalid: '
                                  f'expected a mapping, got a {type(params).__name__}')
            values = merge(values, params)
    return values


def merge(base: dict, overrides: dict) -> dict:
    """``overrides`` merged into a copy of ``base``, mappings key by key."""
    out = copy.deepcopy(base)
    for key, value in overrides.items():
        if isinstance(value, dict) and isinstance(out.get(key), dict):
            out[key] = merge(out[key], value)
        else:
            out[key] = copy.deepcopy(value)
    return out


def node_name_matches(key: str, full_name: str) -> bool:
    """Whether a parameter file's section ``key`` applies to the node ``full_name``."""
    key = '/' + key.lstrip('/')
    pattern = ''.join('(/[^/]+)*' if token == '**' else '/[^/]+' if token == '*'
                      else '/' + re.escape(token) for token in key.split('/')[1:])
    return re.fullmatch(pattern, full_name) is not None


def split_params(values: Mapping[str, Any], classes: tuple[type, ...], where: str) -> tuple:
    """Build several configs from one node's parameters, each from the keys it owns; a key
    that none owns is a ConfigError. Mirrors what a node declares, for checking a parameter
    file before starting the node."""
    owned = {name for cls in classes for name in cls.__dataclass_fields__}
    for key, value in values.items():
        if key not in owned:
            raise ConfigError(f'{where}.{key} is not a known parameter (given {value!r}): '
                              f'expected one of {", ".join(sorted(owned))}')
    return tuple(from_mapping(cls, {k: v for k, v in values.items()
                                    if k in cls.__dataclass_fields__}, where)
                 for cls in classes)


def episode_seed(run_seed: int, episode_index: int) -> int:
    """A seed for one episode: distinct per episode, reproducible per (run_seed, episode)."""
    require(isinstance(run_seed, (int, np.integer)) and run_seed >= 0, 'seed', run_seed,
            'an integer >= 0')
    require(isinstance(episode_index, (int, np.integer)) and episode_index >= 0,
            'episode_index', episode_index, 'an integer >= 0')
    seq = np.random.SeedSequence(int(run_seed), spawn_key=(int(episode_index),))
    # 63 bits keep it a valid ROS 2 integer parameter.
    return int(seq.generate_state(1, np.uint64)[0] >> np.uint64(1))
