"""The gymnasium entry point of ``quad_rl/Hover-v0`` (registered by name in
``quad_rl/__init__.py``, so importing quad_rl imports nothing of this until
``gymnasium.make`` builds the env). Like the command line, it sits on top of both layers: a
graph env imports the ROS side, an in-process one does not."""

from __future__ import annotations

from quad_rl.config import ConfigError


def make_env(graph: str = 'in-process', namespace: str = '', task: dict | None = None,
             sim: dict | None = None, reward: dict | None = None,
             disturbance: dict | None = None, **graph_options):
    """The env of ``gymnasium.make('quad_rl/Hover-v0', ...)``: the hover task with the
    overrides of a training YAML's ``task``, ``sim``, ``reward`` (default mode env) and
    ``disturbance`` sections, in process (``quad_rl.sim.hover_env.HoverEnv``) or over the graph
    (``quad_rl.ros.lockstep_env.LockstepHoverEnv`` with its simulator and reward nodes under
    ``namespace``; ``graph_options`` are its keyword arguments, e.g. ``step_timeout_s``)."""
    from quad_rl.learning.train_config import TrainConfig
    cfg = TrainConfig(graph=graph, task=task or {}, sim=sim or {},
                      reward=reward or {'mode': 'env'}, disturbance=disturbance or {})
    cfg.validate()
    if graph == 'in-process':
        if namespace or graph_options:
            raise ConfigError(f'namespace={namespace!r}, {graph_options} are invalid in '
                              'process: expected them only with a graph')
        from quad_rl.learning.evaluation import in_process_env
        return in_process_env(cfg)
    from quad_rl.ros.lockstep_env import LockstepHoverEnv
    return LockstepHoverEnv(*cfg.configs(), mode=graph, namespace=namespace,
                            disturbance=cfg.disturbance or None, **graph_options)
