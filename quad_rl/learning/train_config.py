"""A training run's configuration (one YAML file, config/train_hover.yaml), checked whole
before anything runs, and the stable-baselines3 algorithms it names."""

from __future__ import annotations

import dataclasses
import re
from pathlib import Path
from typing import Any

from quad_rl.config import (ConfigError, EVAL_SEEDS, field, from_mapping, merge, read_yaml_mapping,
                            require, require_int)
from quad_rl.sim.hover_env import HoverTask, HoverTaskConfig
from quad_rl.sim.physics import SimConfig
from quad_rl.processes import NODE_LOSS_POLICIES
from quad_rl.control.reward import RewardConfig

ALGOS = ('ppo', 'sac', 'a2c')
GRAPHS = ('in-process', 'composed', 'processes', 'external')
NAMESPACE = re.compile(r'(/[A-Za-z_][A-Za-z0-9_]*)+')


@dataclasses.dataclass
class TrainConfig:
    """A training run (config/train_hover.yaml)."""

    algo: str = field('ppo', 'ppo, sac or a2c.')
    seed: int = field(0, 'Seeds Python, NumPy, torch and the envs.')
    total_timesteps: int = field(100000, 'Environment steps to train for.')
    graph: str = field('composed', 'in-process (no ROS), composed (one process, real topics), '
                       'processes (the installed node executables) or external (nodes '
                       'already running, e.g. from launch/train.launch.py).')
    n_envs: int = field(1, 'Parallel envs; over the graph each is a namespaced '
                        'simulator/reward pair (/quad_0, /quad_1, ...).')
    fleet_size: int = field(0, 'Over the graph: 0 = one node set per env (the per-vehicle '
                            'protocol); K >= 1 = fleets of K vehicles, one node set each '
                            '(/fleet_0, /fleet_1, ...), every step one message per hop for '
                            'the whole fleet; n_envs must be a multiple of K.')
    namespaces: list = field([], "The namespaces of the envs' node sets, one per env (empty: "
                             '/quad_0 .. /quad_<n_envs-1>); e.g. those that quad-rl serve '
                             'runs on other hosts, for graph external.')
    normalize: bool = field(True, 'VecNormalize observations and rewards.')
    checkpoint_every_steps: int = field(25000, 'Atomic checkpoint period, steps: at the first '
                                        'rollout boundary after each multiple, where a '
                                        'resumed run continues bit for bit.')
    save_replay_buffer: bool = field(True, 'Off-policy (SAC): write the replay buffer with '
                                     'each checkpoint (checkpoints/latest_replay_buffer.pkl), '
                                     'so a resumed run keeps it: 4 bytes x (2 observations + '
                                     'action + 3) for each of buffer_size transitions, filled '
                                     'or not; 124 MB for the SAC recipe (1 000 000 x 12 + 12 '
                                     '+ 4 + 3 floats).')
    eval_seeds: list = field(list(EVAL_SEEDS), 'Held-out evaluation seeds.')
    eval_every_steps: int = field(0, 'Evaluate the policy in process on eval_seeds every this '
                                  'many steps (0 = only at the end); a row of evals.csv each.')
    stop_distance_m: float = field(0.0, 'With eval_every_steps: stop training at the first '
                                   'evaluation with no crash and a mean distance to target '
                                   'over the last 5 s below this, m (0 = never stop early).')
    torch_threads: int = field(1, 'torch.set_num_threads (tiny networks are faster on one).')
    hyperparameters: dict = field({}, 'Keyword arguments of the SB3 algorithm.')
    task: dict = field({}, 'HoverTaskConfig overrides.')
    sim: dict = field({}, 'SimConfig overrides.')
    reward: dict = field({'mode': 'env'}, 'RewardConfig overrides.')
    disturbance: dict = field({}, "The disturbance node's parameters (config/disturbance.yaml "
                              'form); empty = no disturbance.')
    on_node_loss: str = field('stop', 'When a simulator, disturbance or reward node goes quiet '
                              'mid-episode (over the graph): stop (checkpoint, then exit with '
                              'an error naming the node), wait (cut the episode short and '
                              'wait node_wait_s for the node to be restarted, then go on from '
                              'a fresh episode) or restart (as wait, after restarting the '
                              'node processes the run started itself: graph processes).')
    node_wait_s: float = field(30.0, 'How long wait/restart wait for a lost node to answer '
                               'again, s; then training stops as with stop.')
    init_from: str = field('', 'A finished run folder of quad-rl train whose final policy, '
                           'optimizer state and normalization statistics this run starts from '
                           'instead of fresh ones (a curriculum stage, a fine-tune): the same '
                           'algo, normalize and observation size; empty = a fresh policy.')
    step_timeout_s: float = field(1.5, 'A step with no answer for this long, s, means a node '
                                  'went quiet if one does not answer a probe (or its process '
                                  'exited, which is seen at once); a normal step takes ~1 ms.')
    peer_timeout_s: float = field(10.0, "Over the graph: how long the learner waits for its "
                                  "envs' nodes to appear (their topics and services matched) "
                                  'before it names the missing ones and exits 2, s.')

    def validate(self) -> None:
        require(self.algo in ALGOS, 'algo', self.algo, f'one of {", ".join(ALGOS)}')
        require(self.graph in GRAPHS, 'graph', self.graph, f'one of {", ".join(GRAPHS)}')
        require_int('seed', self.seed, 0, 2**32 - 1)  # what NumPy and SB3 seed with
        for name in ('total_timesteps', 'n_envs', 'checkpoint_every_steps', 'torch_threads'):
            value = getattr(self, name)
            require(isinstance(value, int) and value > 0, name, value, 'an integer > 0')
        require(isinstance(self.eval_every_steps, int) and self.eval_every_steps >= 0,
                'eval_every_steps', self.eval_every_steps, 'an integer >= 0')
        require(isinstance(self.stop_distance_m, (int, float)) and self.stop_distance_m >= 0,
                'stop_distance_m', self.stop_distance_m, 'a value >= 0')
        require(not self.stop_distance_m or self.eval_every_steps, 'stop_distance_m',
                self.stop_distance_m, '0 unless eval_every_steps is set (it stops at an '
                'evaluation)')
        require(isinstance(self.fleet_size, int) and not isinstance(self.fleet_size, bool)
                and self.fleet_size >= 0 and (self.fleet_size == 0
                                              or self.n_envs % self.fleet_size == 0),
                'fleet_size', self.fleet_size, f'0 or an integer >= 1 dividing n_envs '
                f'({self.n_envs})')
        require(not self.fleet_size or self.graph in ('composed', 'processes'), 'fleet_size',
                self.fleet_size, f'0 with graph={self.graph} (fleets run composed or processes)')
        require(not (self.fleet_size and self.namespaces), 'fleet_size', self.fleet_size,
                '0 with namespaces (a fleet names its own, /fleet_<j>)')
        require_namespaces('namespaces', self.namespaces)
        require(not self.namespaces or len(self.namespaces) == self.n_envs, 'namespaces',
                self.namespaces, f'one per env (n_envs={self.n_envs})')
        require(isinstance(self.eval_seeds, list) and len(self.eval_seeds) > 0, 'eval_seeds',
                self.eval_seeds, 'at least one seed')
        require(self.on_node_loss in NODE_LOSS_POLICIES, 'on_node_loss', self.on_node_loss,
                f'one of {", ".join(NODE_LOSS_POLICIES)}')
        require(isinstance(self.node_wait_s, (int, float)) and self.node_wait_s >= 0,
                'node_wait_s', self.node_wait_s, 'a value >= 0')
        for name in ('step_timeout_s', 'peer_timeout_s'):
            value = getattr(self, name)
            require(isinstance(value, (int, float)) and not isinstance(value, bool)
                    and value > 0, name, value, 'a value > 0')
        # Only its type: the run it names is checked when training starts (warm_start_source),
        # so this run's config still loads once that folder is gone.
        require(isinstance(self.init_from, str), 'init_from', self.init_from,
                'a run folder or an empty string')
        require(all(isinstance(s, int) and not isinstance(s, bool) and s >= 0
                    for s in self.eval_seeds), 'eval_seeds', self.eval_seeds,
                'a list of integers >= 0')
        for name in ('hyperparameters', 'disturbance'):  # TrainConfig(...) skips from_mapping
            require(isinstance(getattr(self, name), dict), name, getattr(self, name), 'a mapping')
        _, sim, _ = self.configs()
        # Checked here, not when the run starts: a bad value must not leave a run folder.
        if self.disturbance:
            from quad_rl.disturbances import build_disturbance
            from quad_rl.disturbances.params import parse_ros_parameters
            try:
                build_disturbance(parse_ros_parameters(self.disturbance)[1], sim.ctrl_dt_s)
            except ConfigError as exc:
                raise ConfigError(f'disturbance.{exc}') from None
        if self.hyperparameters:
            _check_hyperparameters(self.algo, self.hyperparameters)

    def configs(self) -> tuple[HoverTaskConfig, SimConfig, RewardConfig]:
        return (from_mapping(HoverTaskConfig, self.task, 'task'),
                from_mapping(SimConfig, self.sim, 'sim'),
                from_mapping(RewardConfig, self.reward, 'reward'))


def observation_size(cfg: TrainConfig) -> int:
    task, sim, _ = cfg.configs()
    return HoverTask(task, sim).observation_space.shape[0]


def warm_start_source(cfg: TrainConfig) -> Path | None:
    """The run folder ``cfg.init_from`` names, checked to fit ``cfg``, or None: a ConfigError
    naming init_from before anything of the new run is written."""
    if not cfg.init_from:
        return None
    source = Path(cfg.init_from).expanduser()
    expected = 'a finished run folder of quad-rl train (with config.yaml and final.zip)'
    require((source / 'final.zip').is_file() and (source / 'config.yaml').is_file(),
            'init_from', cfg.init_from, expected)
    other = load_train_config(source / 'config.yaml')
    for name, have, want in (('algo', other.algo, cfg.algo),
                             ('normalize', other.normalize, cfg.normalize),
                             ('observation size', observation_size(other),
                              observation_size(cfg))):
        require(have == want, 'init_from', cfg.init_from,
                f'a run of the same {name} as this one, {want!r} (it has {have!r})')
    require(not cfg.normalize or (source / 'final_vecnormalize.pkl').is_file(), 'init_from',
            cfg.init_from, f'{expected} and final_vecnormalize.pkl')
    return source


def require_namespaces(name: str, values: Any) -> None:
    """Distinct ROS namespaces, each absolute (/quad_0, /lab/quad_1)."""
    require(isinstance(values, list) and len(set(map(str, values))) == len(values)
            and all(isinstance(v, str) and NAMESPACE.fullmatch(v) for v in values),
            name, values, 'distinct ROS namespaces such as /quad_0')


def load_train_config(path: str | Path, overrides: dict[str, Any] | None = None,
                      params: dict[str, Any] | None = None) -> TrainConfig:
    """The config of a training YAML; ``params`` (nested, e.g. the learner's ROS parameters)
    merged into it section by section, then the ``overrides`` that are not None over it."""
    data = merge(read_yaml_mapping(path, 'training config'), params or {})
    data.update({k: v for k, v in (overrides or {}).items() if v is not None})
    return from_mapping(TrainConfig, data)


# What `quad-rl train --resume RUN` may change from the run's own config.yaml (recorded in
# RUN/resumes.yaml): the budget, and where the envs run (every graph gives the same
# trajectories); a change to any other field would not continue the same run.
RESUME_CHANGES = ('total_timesteps', 'graph', 'namespaces')


def resume_config(run_dir: str | Path, overrides: dict[str, Any]) -> tuple[TrainConfig, dict]:
    """The stored config of a run to resume, with the ``overrides`` that are not None applied
    if they are in RESUME_CHANGES (any other that differs is a ConfigError); returns it and the
    changes, ``{field: [stored, new]}``."""
    path = Path(run_dir) / 'config.yaml'
    if not path.is_file():
        raise ConfigError(f'--resume {run_dir} is not a run folder of quad-rl train: expected '
                          f'it to hold config.yaml')
    cfg = load_train_config(path)
    changes = {}
    for name, value in overrides.items():
        if value is None or value == getattr(cfg, name):
            continue
        if name not in RESUME_CHANGES:
            raise ConfigError(f'{name}={value!r} cannot change on --resume (the run has '
                              f'{getattr(cfg, name)!r}): expected only '
                              f'{", ".join(RESUME_CHANGES)} to change')
        changes[name] = [getattr(cfg, name), value]
    cfg = load_train_config(path, {k: new for k, (_, new) in changes.items()})
    return cfg, changes


def record_resume(run_dir: Path, changes: dict) -> None:
    """Append one entry to RUN/resumes.yaml: when the run was resumed and what changed."""
    import time
    import yaml
    entry = {'resumed_at': time.strftime('%Y-%m-%dT%H:%M:%S%z'), 'changes': changes}
    with (Path(run_dir) / 'resumes.yaml').open('a') as f:
        f.write(yaml.safe_dump([entry], sort_keys=False))


# A YAML value's type -> (the annotations it satisfies, how to say it).
_YAML_KINDS = {bool: ((bool,), 'true or false'), int: ((int, float), 'an integer'),
               float: ((float,), 'a number'), str: ((str,), 'a string'),
               list: ((list, tuple), 'a list'), tuple: ((tuple,), 'a list'),
               dict: ((dict,), 'a mapping'),
               type(None): ((type(None),), 'null')}


def _check_hyperparameters(algo: str, values: dict) -> None:
    """Each key a keyword of the SB3 algorithm, with a value of a type its annotation allows
    (SB3 itself would fail later, after the run folder was made)."""
    import inspect
    own = {'self', 'policy', 'env', 'seed', 'device', 'tensorboard_log', 'verbose',
           '_init_setup_model'}
    known = {name: p.annotation for name, p in inspect.signature(
        algorithm_class(algo).__init__).parameters.items() if name not in own}
    for key, value in values.items():
        if key not in known:
            raise ConfigError(f'hyperparameters.{key} is not a known parameter of '
                              f'{algo.upper()} (given {value!r}): expected one of '
                              f'{", ".join(sorted(known))}')
        allowed = _plain_types(known[key])
        if allowed and not any(t in allowed for t in _YAML_KINDS.get(type(value), ((),))[0]):
            raise ConfigError(f'hyperparameters.{key}={value!r} is invalid: expected '
                              + ' or '.join(dict.fromkeys(_YAML_KINDS[t][1] for t in allowed)))


def _plain_types(annotation) -> tuple:
    """The plain types (bool, int, float, str, list, tuple, dict, None) that an annotation
    allows, callables left out (YAML cannot give one); () when it allows anything else."""
    import collections.abc
    import types
    import typing
    union = (isinstance(annotation, types.UnionType)
             or typing.get_origin(annotation) is typing.Union)
    out = []
    for member in typing.get_args(annotation) if union else (annotation,):
        origin = typing.get_origin(member) or member
        if origin is collections.abc.Callable:
            continue
        if origin not in _YAML_KINDS:
            return ()
        out.append(origin)
    return tuple(out)


def algorithm_class(name: str):
    from stable_baselines3 import A2C, PPO, SAC
    return {'ppo': PPO, 'sac': SAC, 'a2c': A2C}[name]
