"""The commands of the README and of every docs page (docs/*.md) run as written. Every command
line of their ```bash blocks is in COMMANDS: either how the test runs it or why it is not cheap
enough to (a new command fails the first test until it is classified here). The runnable ones
run block by block, in a folder of their own, in a ROS domain of their own: a node or server is
started and waited for (its ready line), the others run to exit status 0 while those run, then
the started ones are stopped with SIGINT and must end without a traceback. A command that
several pages (or blocks) repeat runs once: a block runs only if it has a runnable command no
larger block has run. As written means: optional ``[--...]`` groups left out, ``ros2 run
quad_rl X`` as the file it runs (install/quad_rl/lib/quad_rl/X, as the pages say: there is no
ros2 CLI here), ``bags/NAME`` a bag the test wrote there, and /tmp paths inside the test's
folder."""

from __future__ import annotations

import os
import re
import signal
import subprocess
import time
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parents[1]

# How a command runs: to exit status 0, or started until its ready line appears.
EXITS = ('exits',)


def serves(ready: str) -> tuple[str, str]:
    return ('serves', ready)


def not_cheap(reason: str) -> tuple[str, str]:
    return ('not cheap', reason)


TRAINS = 'trains a policy (minutes)'
COMMANDS = {
    'tools/main.sh': not_cheap(TRAINS + ' until it hovers: the main job'),
    'tools/test.sh': not_cheap('the whole test suite, this test included'),
    'tools/test.sh -m "not slow"': not_cheap('the fast part of the suite, this test included'),
    '. tools/setup.sh': not_cheap('sets up the venv and builds with colcon into the calling '
                                  'shell; every run of the suite has done it first'),
    # One 8 s episode each, flown over the graph in a few seconds.
    'quad-rl fly --policy hover': EXITS,
    'quad-rl fly --policy robust': EXITS,
    'quad-rl fly --policy hover --view': not_cheap(
        'flies at real time and serves port 8765; test_pretrained.py flies --view with a '
        'Foxglove client on a free port'),
    'ros2 run quad_rl simulator --ros-args --params-file '
    'install/quad_rl/share/quad_rl/config/simulator.yaml': serves('simulator ready'),
    'ros2 run quad_rl disturbance --ros-args --params-file '
    'install/quad_rl/share/quad_rl/config/disturbance.yaml': serves('disturbance ready'),
    'ros2 run quad_rl reward --ros-args --params-file '
    'install/quad_rl/share/quad_rl/config/reward.yaml': serves('reward ready'),
    # Flies its parameter file's one episode against the three above.
    'ros2 run quad_rl controller --ros-args --params-file '
    'install/quad_rl/share/quad_rl/config/controller.yaml': EXITS,
    'ros2 run quad_rl learner [--config ...] [--steps N]': not_cheap(
        TRAINS + '; test_learner.py runs it with a budget of 64 steps'),
    'ros2 run quad_rl markers --ros-args -p namespaces:="[\'/quad_0\']"': serves(
        'markers of /quad_0'),
    'quad-rl export RUN [--format onnx] [--out FILE.onnx] [--check 1000]': not_cheap(
        'needs a trained run (RUN); test_export.py exports one'),
    'ros2 run quad_rl controller --ros-args -p policy_onnx:=RUN/policy.onnx': not_cheap(
        'needs an exported policy; test_export.py flies one'),
    'ROS_DOMAIN_ID=7 quad-rl train --n-envs 2 ...': not_cheap(TRAINS),
    'quad-rl train --config config/train_robust.yaml --out runs/robust1': not_cheap(
        TRAINS + ': the robust recipe, 300 000 steps'),
    'quad-rl train --config config/train_robust_randomized.yaml --init-from '
    'runs/robust1/RUN --out runs/robust2': not_cheap(
        TRAINS + ' from RUN; test_training.py starts a run from another'),
    'quad-rl train --config config/train_robust_randomized.yaml --init-from '
    'runs/robust2/RUN --out runs/robust3': not_cheap(
        TRAINS + ' from RUN; test_training.py starts a run from another'),
    'quad-rl view --domain 7 --namespaces /quad_0 /quad_1 [--port 8765] [--rate-hz 30]':
        not_cheap('joins domain 7 and binds port 8765, both shared on this host; '
                  'test_viewer.py runs the viewer on a free port'),
    'ros2 run quad_rl viewer --ros-args -p namespaces:="[\'/quad_0\']" -p port:=8765':
        not_cheap('binds port 8765, shared on this host; test_viewer.py runs it'),
    'quad-rl serve [--config RECIPE.yaml] [--namespaces /quad_0 /quad_1] [--peers ADDR ...] '
    '[--no-restart] [--out runs/serve]': serves('serving /quad_0'),
    'quad-rl train --config RECIPE.yaml --graph external --namespaces /quad_0 /quad_1 '
    '/quad_2 [--peers ADDR ...]': not_cheap(TRAINS + ' over node sets on other hosts'),
    'ray get-auth-token --generate > /dev/null': not_cheap(
        "writes this host's ~/.ray/auth_token, which every Ray cluster started here then "
        'wants; test_experiments.py gives its cluster a token of its own'),
    'RAY_AUTH_MODE=token ray start --head --port 6379 --num-cpus 2': not_cheap(
        'starts a Ray cluster head that outlives the command'),
    'RAY_AUTH_MODE=token ray start --address HEAD_IP:6379 --num-cpus 2': not_cheap(
        'needs a Ray head (HEAD_IP)'),
    'quad-rl experiment fig4_single_pid --backend ray --address HEAD_IP:6379 --out '
    '/nfs/studies': not_cheap('needs a Ray head (HEAD_IP); trains a study'),
    'ros2 run quad_rl recorder --ros-args -p namespaces:="[\'/quad_0\']" -p out_dir:=bags':
        serves('recording'),
    'quad-rl replay bags/NAME [--rate 2 | --max-speed] [--episode 3] '
    '[--remap /quad_0/odom:=/odom]': EXITS,
    'ros2 run quad_rl replay bags/NAME': EXITS,
    'quad-rl report bags/NAME [--episode-figures N]': EXITS,
    'quad-rl info bags/NAME': EXITS,
    'quad-rl disturbances --duration 20 --seed 0 --png docs/disturbances.png --csv /tmp/d.csv':
        EXITS,
    'nice -n 5 python bench/bench_soak.py --steps 1000000': not_cheap(
        'a million steps (about half an hour)'),
}


# The studies of docs/results.md, as they were run there.
STUDY = not_cheap('trains a study at a costly budget (30 to 100 runs); test_experiments.py '
                  'runs every shipped study at its tiny budget')
COMMANDS.update({f'quad-rl experiment {study} --jobs 2{only}': STUDY for study, only in [
    ('attention_primary --budget converged',
     ' --only reward=original,mean,focused termination=clipped'),
    ('attention_primary --budget converged', ' --only reward=learned termination=clipped'),
    ('attention_primary --budget converged', ' --only reward=mean,focused termination=printed'),
    ('attention_primary --budget converged', ' --only reward=attention termination=clipped'),
    ('attention_primary --budget converged',
     ' --only reward=original,attention termination=printed'),
    ('attention_primary --budget converged', ' --only reward=learned termination=printed'),
    ('attention_primary --budget paper', ''),
    ('attention_k --budget paper', ''),
    ('attention_recipe --budget converged', ''),
    ('fig7_12_disturbances --budget converged', ' --only algo=ppo variant=attention,original'),
    ('fig7_12_disturbances --budget converged',
     ' --only algo=ppo variant=no_attention,attention_clean'),
    ('fig4_single_pid --budget converged', ''),
    ('fig4_single_pid --budget paper', ''),
    ('fig5_6_learning_rates --budget paper', ''),
    ('fig13_wind --budget converged', ' --only algo=ppo'),
]})


PAGES = [ROOT / 'README.md', *sorted((ROOT / 'docs').glob('*.md'))]


def page_blocks(page: Path) -> list[list[str]]:
    """The command lines of each ```bash block of a page: continuation lines joined, comments
    and blank lines dropped, spaces collapsed."""
    blocks = re.findall(r'^```bash\n(.*?)^```', page.read_text(), re.M | re.S)
    out = []
    for block in blocks:
        lines = []
        for line in block.replace('\\\n', ' ').splitlines():
            line = re.sub(r'(^|\s)#.*', '', line).strip()
            if line:
                lines.append(' '.join(line.split()))
        out.append(lines)
    return out


def readme_blocks() -> list[list[str]]:
    """The command lines of every ```bash block of the README and the docs pages."""
    return [block for page in PAGES for block in page_blocks(page)]


def test_every_readme_command_is_run_here_or_says_why_not():
    found = {c: page.relative_to(ROOT) for page in PAGES for block in page_blocks(page)
             for c in block}
    assert not {c: p for c, p in found.items() if c not in COMMANDS}, 'classify them in COMMANDS'
    assert not [c for c in COMMANDS if c not in found], 'no longer in the README or docs/'


def as_written(command: str, folder: Path) -> str:
    command = re.sub(r'\s\[--[^\]]*\]', '', command)
    command = re.sub(r'^ros2 run quad_rl (\S+)', r'install/quad_rl/lib/quad_rl/\1', command)
    return command.replace('/tmp/', f'{folder}/tmp/')


def runnable_blocks(blocks: list[list[str]]) -> list[list[str]]:
    """Each block's runnable commands, every command run once: the blocks largest first, a
    block kept only if it runs a command no kept block runs (a page repeating another's
    commands adds no run)."""
    runnable = [[c for c in block if COMMANDS.get(c, ('not cheap',))[0] != 'not cheap']
                for block in blocks]
    kept, covered = [], set()
    for block in sorted((b for b in runnable if b), key=len, reverse=True):
        if not set(block) <= covered:
            kept.append(block)
            covered |= set(block)
    return kept


RUNNABLE = runnable_blocks(readme_blocks())


@pytest.mark.slow
@pytest.mark.parametrize('block', RUNNABLE, ids=lambda b: b[0][:40])
def test_the_readme_block_runs_as_written(block, ros_env, tmp_path):
    from test_bags import flight_bag
    (tmp_path / 'install').symlink_to(ROOT / 'install')
    for folder in ('docs', 'tmp', 'bags'):
        (tmp_path / folder).mkdir()
    flight_bag(tmp_path / 'bags' / 'NAME', with_reward=False)
    started = []
    try:
        for i, command in enumerate(block):
            kind = COMMANDS[command]
            log = tmp_path / f'{i}.log'
            with log.open('w') as out:
                proc = subprocess.Popen(['bash', '-c', as_written(command, tmp_path)],
                                        cwd=tmp_path, env=ros_env, stdout=out,
                                        stderr=subprocess.STDOUT, start_new_session=True)
            if kind == EXITS:
                try:
                    assert proc.wait(timeout=60) == 0, (command, log.read_text()[-2000:])
                finally:
                    if proc.poll() is None:
                        os.killpg(proc.pid, signal.SIGKILL)
                continue
            started.append((command, proc, log))
            deadline = time.monotonic() + 30
            while kind[1] not in log.read_text():
                assert proc.poll() is None and time.monotonic() < deadline, (
                    command, log.read_text()[-2000:])
                time.sleep(0.05)
    finally:
        for command, proc, log in started:
            if proc.poll() is None:
                os.killpg(proc.pid, signal.SIGINT)
        for command, proc, log in started:
            try:
                proc.wait(timeout=20)
            except subprocess.TimeoutExpired:
                os.killpg(proc.pid, signal.SIGKILL)
                proc.wait()
    for command, proc, log in started:
        assert 'Traceback' not in log.read_text(), (command, log.read_text()[-2000:])
