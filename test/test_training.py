"""Training PPO, SAC and A2C over the ROS graph: end to end, checkpoint, resume."""

from __future__ import annotations

import json

import pytest

from quad_rl.training import TrainConfig, load_train_config, train
from quad_rl.graph import share_dir

SHORT = {'task': {'episode_s': 2.0}, 'eval_seeds': [10000, 10001],
         'checkpoint_every_steps': 256}


def config(**overrides) -> TrainConfig:
    values = dict(SHORT, **overrides)
    cfg = TrainConfig(**values)
    cfg.validate()
    return cfg


@pytest.mark.slow
@pytest.mark.parametrize('algo, hyper', [
    ('ppo', {'n_steps': 256, 'batch_size': 64}),
    ('a2c', {'n_steps': 16}),
    ('sac', {'learning_starts': 200, 'batch_size': 64}),
])
def test_each_algorithm_trains_over_the_graph_checkpoints_and_resumes(
        ros_env, tmp_path, algo, hyper):
    cfg = config(algo=algo, graph='composed', total_timesteps=1024 if algo != 'sac' else 512,
                 hyperparameters=hyper)
    run = train(cfg, tmp_path, progress=False)
    assert (run / 'checkpoints' / 'latest.zip').exists() and (run / 'final.zip').exists()
    first = json.loads((run / 'eval.json').read_text())
    assert first['train_steps'] == cfg.total_timesteps
    more = config(algo=algo, graph='composed', total_timesteps=2 * cfg.total_timesteps,
                  hyperparameters=hyper)
    train(more, tmp_path, resume=run, progress=False)
    second = json.loads((run / 'eval.json').read_text())
    assert second['train_steps'] == 2 * cfg.total_timesteps
    assert len(second['episodes']) == 2 and (run / 'eval.png').stat().st_size > 0


@pytest.mark.slow
def test_training_in_process_and_over_the_graph_learn_the_same_policy(ros_env, tmp_path):
    # Same seed, same steps: the graph hands the learner exactly what the in-process env does,
    # so PPO's updates, and the evaluation of what it learned, agree to the bit.
    results = []
    for graph in ('in-process', 'composed'):
        cfg = config(graph=graph, total_timesteps=512,
                     hyperparameters={'n_steps': 256, 'batch_size': 64})
        run = train(cfg, tmp_path / graph, progress=False)
        results.append(json.loads((run / 'eval.json').read_text()))
    assert [e['distance_last_5s_m'] for e in results[0]['episodes']] == [
        e['distance_last_5s_m'] for e in results[1]['episodes']]


def test_the_shipped_config_loads_and_bad_values_are_one_line_errors(tmp_path):
    cfg = load_train_config(share_dir() / 'config' / 'train_hover.yaml')
    assert cfg.algo in ('ppo', 'sac', 'a2c')
    bad = tmp_path / 'bad.yaml'
    for text, name in (('algo: dqn', 'algo'), ('total_timesteps: -5', 'total_timesteps'),
                       ('task: {episode_s: 0}', 'episode_s'), ('lr: 1', 'lr')):
        bad.write_text(text)
        with pytest.raises(ValueError) as err:
            load_train_config(bad)
        assert name in str(err.value) and '\n' not in str(err.value)
