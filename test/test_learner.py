"""``ros2 run quad_rl learner ... --ros-args ...``: the ROS arguments that make sense for the
learner reach the graph it joins (``-r __ns:=`` the namespace of the node set it drives, ``-p``
and ``--params-file`` the training config's keys), and every other one is refused in a line,
exit status 2, instead of being dropped."""

from __future__ import annotations

import json
import os
import signal
import subprocess

import pytest
import yaml

from quad_rl.cli import learner_main
from quad_rl.ros.graph import node_executable

REFUSED = [
    (['--ros-args', '--log-level', 'debug'], "'--log-level' is not supported"),
    (['--ros-args', '-r', 'odom:=/x'], '-r odom:=/x is invalid'),
    (['--ros-args', '-r', '__node:=trainer'], '-r __node:=trainer is invalid'),
    (['--ros-args', '-p'], "Couldn't parse parameter override rule: '-p --' (rcl)"),
    (['--namespaces', '/b', '--ros-args', '-r', '__ns:=/a'], "either it or --namespaces"),
    (['--ros-args', '-r', '__ns:=relative'], "Couldn't parse remap rule: '-r __ns:=relative'"),
    (['--ros-args', '-p', 'seed:=-1'], 'seed=-1 is invalid'),
    (['--ros-args', '-p', 'task.action_scale:=fast'], "action_scale='fast'"),
    (['--ros-args', '-p', 'sede:=1'], 'sede'),
    (['--resume', 'runs/x', '--ros-args', '-p', 'seed:=1'], 'cannot be given with --resume'),
]


@pytest.mark.parametrize('argv, words', REFUSED, ids=[' '.join(a) for a, _ in REFUSED])
def test_a_ros_argument_the_learner_cannot_apply_is_one_line_and_exit_2(
        argv, words, capsys, tmp_path):
    assert learner_main(argv + ['--', '--out', str(tmp_path)]) == 2
    err = capsys.readouterr().err.strip()
    assert err.startswith('learner: error: ') and words in err and '\n' not in err, err
    assert not any(tmp_path.iterdir())


def test_parameter_files_apply_to_the_learner_under_p(tmp_path):
    from quad_rl.cli import learner_ros_args
    (tmp_path / 'p.yaml').write_text(yaml.safe_dump({
        '/**/learner': {'ros__parameters': {'seed': 3, 'task': {'action_scale': 0.2}}},
        '/other/learner': {'ros__parameters': {'seed': 9}}}))
    args = ['-p', 'seed:=5', '--params-file', str(tmp_path / 'p.yaml'), '-r', '__ns:=/lab']
    assert learner_ros_args(args) == ('/lab', {'seed': 5, 'task': {'action_scale': 0.2}})


def test_parameter_values_are_read_as_rcl_reads_them():
    """``1e9`` is a number to rcl (and in the training YAML files), not the string PyYAML's
    YAML 1.1 makes of it."""
    from quad_rl.cli import learner_ros_args
    args = ['-p', 'task.episode_s:=1e9', '-p', 'hyperparameters.learning_rate:=3e-4',
            '-p', 'eval_seeds:=[10000, 10001]']
    assert learner_ros_args(args) == (None, {
        'task': {'episode_s': 1e9}, 'hyperparameters': {'learning_rate': 3e-4},
        'eval_seeds': [10000, 10001]})


@pytest.mark.slow
def test_the_learner_trains_on_the_node_set_its_ros_arguments_name(ros_env, ros_namespace,
                                                                   tmp_path):
    serve = subprocess.Popen(['quad-rl', 'serve', '--namespaces', ros_namespace, '--out',
                              str(tmp_path / 'serve')], env=ros_env, stdout=subprocess.DEVNULL,
                             stderr=subprocess.DEVNULL, start_new_session=True)
    try:
        learner = subprocess.run(
            [str(node_executable('learner')), '--no-record', '--out', str(tmp_path / 'runs'),
             '--ros-args', '-r', f'__ns:={ros_namespace}', '-p', 'total_timesteps:=64',
             '-p', 'hyperparameters.n_steps:=64', '-p', 'hyperparameters.batch_size:=64',
             '-p', 'eval_seeds:=[10000]'],
            env=ros_env, capture_output=True, text=True, timeout=120)
    finally:
        os.killpg(serve.pid, signal.SIGINT)
        serve.wait(timeout=30)
    assert learner.returncode == 0, learner.stderr[-3000:]
    run = next((tmp_path / 'runs').iterdir())
    cfg = yaml.safe_load((run / 'config.yaml').read_text())
    assert (cfg['graph'], cfg['namespaces'], cfg['n_envs']) == ('external', [ros_namespace], 1)
    assert (cfg['hyperparameters']['n_steps'], cfg['hyperparameters']['gamma']) == (64, 0.995)
    assert json.loads((run / 'eval.json').read_text())['train_steps'] == 64
