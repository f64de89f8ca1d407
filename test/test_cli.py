"""The quad-rl command line explains itself: help on every option, --version, an --help that
imports none of the heavy modules, and --algo picking its algorithm's recipe."""

from __future__ import annotations

import argparse
import re
import subprocess
import sys

import pytest
import yaml

from quad_rl.cli import build_parser, train_config
from quad_rl.disturbances.cli import build_parser as disturbances_parser
from quad_rl.paths import share_dir

SUBCOMMANDS = ['fly', 'train', 'serve', 'eval', 'bench', 'report', 'info', 'experiment',
               'tune', 'robustness', 'focus', 'replay', 'disturbances']
# What a --help must not wait for (seconds of imports between them).
HEAVY = ('torch', 'stable_baselines3', 'pybullet', 'scipy', 'rclpy', 'matplotlib', 'rosbags')


def _parsers():
    from quad_rl.ros.nodes.replay import build_parser as replay_parser
    top = build_parser()
    yield 'quad-rl', top
    for action in top._actions:
        if isinstance(action, argparse._SubParsersAction):
            for name, parser in action.choices.items():
                if parser.add_help:  # the others are the modules' own parsers, below
                    yield name, parser
    yield 'disturbances', disturbances_parser()
    yield 'replay', replay_parser()


def test_every_option_of_every_command_has_help():
    missing = [f'{name} {"/".join(a.option_strings) or a.dest}' for name, parser in _parsers()
               for a in parser._actions
               if not isinstance(a, argparse._SubParsersAction) and not a.help]
    assert not missing


def test_version_is_the_package_version(capsys):
    version = re.search(r'<version>(.+)</version>',
                        (share_dir() / 'package.xml').read_text()).group(1)
    with pytest.raises(SystemExit) as done:
        build_parser().parse_args(['--version'])
    assert done.value.code == 0 and capsys.readouterr().out.strip() == f'quad-rl {version}'


@pytest.mark.parametrize('command', SUBCOMMANDS)
def test_help_imports_none_of_the_heavy_modules(command):
    code = ('import sys\nfrom quad_rl.cli import main\ntry:\n'
            f'    main([{command!r}, "--help"])\nexcept SystemExit:\n    pass\n'
            f'print(sorted(m for m in {HEAVY!r} if m in sys.modules))')
    proc = subprocess.run([sys.executable, '-c', code], capture_output=True, text=True,
                          timeout=60)
    assert proc.returncode == 0, proc.stderr
    assert 'usage: quad-rl' in proc.stdout
    assert proc.stdout.strip().splitlines()[-1] == '[]'


@pytest.mark.parametrize('algo, recipe', [('ppo', 'train_hover.yaml'),
                                          ('sac', 'train_sac.yaml'),
                                          ('a2c', 'train_a2c.yaml')])
def test_algo_without_config_trains_that_algorithms_recipe(algo, recipe):
    cfg, _ = train_config(build_parser().parse_args(['train', '--algo', algo]))
    shipped = yaml.safe_load((share_dir() / 'config' / recipe).read_text())
    assert shipped['algo'] == cfg.algo == algo
    assert cfg.hyperparameters == shipped['hyperparameters']
