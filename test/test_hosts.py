"""Across hosts: network-namespace hosts on a bridge (tools/hosts.sh), the explicit switch
that takes DDS off localhost (QUAD_RL_PEERS / --peers), `quad-rl serve` running a host's node
sets, a learner on a third host training over them exactly as in process, and a host's link
going down mid-episode."""

from __future__ import annotations

import json
import re
import signal
import subprocess
import sys
import time
import xml.etree.ElementTree as ET
from pathlib import Path

import numpy as np
import pytest

from namespace_hosts import namespace_hosts, skip_unless_possible
from quad_rl.cli import main
from quad_rl.config import ConfigError
from quad_rl.processes import ros_environment
from waits import wait_for

# A PPO run short enough for a test: 2 s episodes, rollouts of 128 steps per env.
RECIPE = """\
algo: ppo
seed: 3
total_timesteps: {steps}
checkpoint_every_steps: 100000
eval_seeds: [10000, 10001]
on_node_loss: {on_node_loss}
node_wait_s: 20.0
task: {{episode_s: 2.0, action_scale: 0.15, action_history_steps: 0}}
reward: {{mode: env, k_exponent: 0.3}}  # not the shipped one: serve must use this file
hyperparameters: {{n_steps: 128, batch_size: 64}}
"""


def recipe(path: Path, steps: int, on_node_loss: str = 'stop') -> Path:
    path.write_text(RECIPE.format(steps=steps, on_node_loss=on_node_loss))
    return path


# -- the hosts ------------------------------------------------------------------------------

def udp_listener(hosts, i: int, port: int, timeout_s: float = 5.0) -> subprocess.Popen:
    """On host i: print the source address of the first datagram to ``port`` (nothing if
    none comes within ``timeout_s``)."""
    code = ('import socket\ns = socket.socket(socket.AF_INET, socket.SOCK_DGRAM)\n'
            f's.bind(("0.0.0.0", {port}))\ns.settimeout({timeout_s})\nprint("ready", flush=True)\n'
            'try:\n    data, src = s.recvfrom(64)\n    print(src[0], data.decode())\n'
            'except TimeoutError:\n    pass\n')
    proc = subprocess.Popen(hosts.command(i, [sys.executable, '-c', code]),
                            stdout=subprocess.PIPE, text=True)
    assert proc.stdout.readline().strip() == 'ready'
    return proc


def udp_send(hosts, i: int, address: str, port: int, text: str) -> None:
    code = ('import socket; socket.socket(socket.AF_INET, socket.SOCK_DGRAM).sendto('
            f'{text!r}.encode(), ({address!r}, {port}))')
    subprocess.run(hosts.command(i, [sys.executable, '-c', code]), check=True)


def netns_list() -> str:
    return subprocess.run(['ip', 'netns', 'list'], capture_output=True, text=True).stdout


def root_links() -> list[str]:
    out = subprocess.run(['ip', '-o', 'link'], capture_output=True, text=True).stdout
    return sorted(line.split(':')[1].strip() for line in out.splitlines())


def test_the_hosts_reach_each_other_over_the_bridge_and_leave_this_machine_untouched():
    skip_unless_possible()
    before = root_links()
    with namespace_hosts(3) as hosts:
        assert root_links() == before  # nothing of the bridge is in this machine's network
        assert len(set(hosts.addresses)) == 3
        listener = udp_listener(hosts, 2, 7400)
        udp_send(hosts, 0, hosts.addresses[2], 7400, 'hello')
        assert listener.communicate(timeout=10)[0].split() == [hosts.addresses[0], 'hello']
        for i, name in enumerate(hosts.names):  # a loopback of its own, up, on each host
            lo = subprocess.run(['ip', '-n', name, '-o', 'addr', 'show', 'lo'],
                                capture_output=True, text=True).stdout
            assert '127.0.0.1/8' in lo
        hosts.link(0, 'down')  # what the link-down test relies on
        listener = udp_listener(hosts, 2, 7401, timeout_s=1.0)
        subprocess.run(hosts.command(0, [sys.executable, '-c', 'import socket\ntry:\n    '
                                         'socket.socket(socket.AF_INET, socket.SOCK_DGRAM)'
                                         f'.sendto(b"x", ({hosts.addresses[2]!r}, 7401))\n'
                                         'except OSError:\n    pass']), check=True)
        assert listener.communicate(timeout=10)[0] == ''  # timed out: nothing came
        listener.wait()


def test_the_hosts_and_what_runs_in_them_are_gone_when_a_test_fails():
    with pytest.raises(RuntimeError, match='the test failed'):
        with namespace_hosts(2) as hosts:
            sleeper = subprocess.Popen(hosts.command(0, ['sleep', '60']))
            wait_for(lambda: hosts.pids(0), 5, 'the sleeper runs on host 0')
            raise RuntimeError('the test failed')
    assert sleeper.wait(timeout=5) == -signal.SIGKILL
    assert not any(name in netns_list() for name in hosts.names + [f'{hosts.prefix}sw'])


def test_hosts_sh_rejects_a_bad_prefix_in_one_line():
    proc = subprocess.run(['tools/hosts.sh', 'up', 'bad prefix'], capture_output=True,
                          text=True, cwd=Path(__file__).resolve().parents[1])
    assert proc.returncode == 2 and proc.stderr.count('\n') == 1
    assert "PREFIX=bad prefix is invalid" in proc.stderr


# -- the switch -----------------------------------------------------------------------------

def test_peers_switch_discovery_to_the_subnet_with_a_unicast_udp_profile(monkeypatch):
    monkeypatch.setenv('ROS_DOMAIN_ID', '5')
    monkeypatch.delenv('QUAD_RL_PEERS', raising=False)
    assert ros_environment()['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'LOCALHOST'
    monkeypatch.setenv('QUAD_RL_PEERS', '10.1.0.2, 10.1.0.3 10.1.0.2')
    env = ros_environment()
    assert env['ROS_AUTOMATIC_DISCOVERY_RANGE'] == 'SUBNET' and env['ROS_DOMAIN_ID'] == '5'
    ns = {'p': 'http://www.eprosima.com/XMLSchemas/fastRTPS_Profiles'}
    root = ET.parse(env['FASTRTPS_DEFAULT_PROFILES_FILE']).getroot()
    peers = [a.text for a in root.iterfind('.//p:initialPeersList//p:address', ns)]
    assert peers == ['127.0.0.1', '10.1.0.2', '10.1.0.3']
    assert root.find('.//p:useBuiltinTransports', ns).text == 'false'  # no shared memory
    assert [t.text for t in root.iterfind('.//p:transport_descriptor/p:type', ns)] == ['UDPv4']
    monkeypatch.setenv('QUAD_RL_PEERS', '10.1.0.2 lab-pc')
    with pytest.raises(ConfigError, match="QUAD_RL_PEERS: 'lab-pc' is invalid: expected the "
                       'IPv4 address'):
        ros_environment()
    monkeypatch.setenv('QUAD_RL_PEERS', '10.1.0.2')
    monkeypatch.delenv('ROS_DOMAIN_ID')
    with pytest.raises(ConfigError, match='ROS_DOMAIN_ID is not set'):
        ros_environment()


@pytest.mark.parametrize('argv, message', [
    (['serve', '--namespaces', 'quad_0'], "--namespaces=['quad_0'] is invalid"),
    (['serve', '--peers', '10.0.0.300'], "'10.0.0.300' is invalid"),
    (['train', '--graph', 'external', '--namespaces', '/q', '/q'],
     "namespaces=['/q', '/q'] is invalid"),
    (['train', '--graph', 'external', '--namespaces', '/a', '/b', '--n-envs', '3'],
     'expected one per env (n_envs=3)'),
])
def test_bad_namespaces_and_peers_are_one_line_errors(tmp_path, capsys, monkeypatch, argv,
                                                      message):
    monkeypatch.setenv('ROS_DOMAIN_ID', '5')
    assert main(argv + ['--out', str(tmp_path / 'out')]) == 2
    err = capsys.readouterr().err
    assert err.count('\n') == 1 and message in err, err
    assert not (tmp_path / 'out').exists()


# -- end to end ----------------------------------------------------------------------------

def serve(hosts, i: int, namespaces: list[str], config: Path, out: Path, env: dict):
    """`quad-rl serve` on host i, its output in out/serve<i>.txt."""
    log = open(out / f'serve{i}.txt', 'w')
    return subprocess.Popen(hosts.command(i, [
        'quad-rl', 'serve', '--config', str(config), '--namespaces', *namespaces,
        '--peers', *hosts.addresses, '--out', str(out / f'serve{i}')]),
        env=env, stdout=log, stderr=subprocess.STDOUT, start_new_session=True)


def node_pids(hosts, i: int, name: str) -> list[int]:
    return [p for p in hosts.pids(i)
            if f'/lib/quad_rl/{name}' in Path(f'/proc/{p}/cmdline').read_text()]


@pytest.mark.slow
def test_ppo_over_node_sets_on_two_hosts_learns_what_it_learns_in_process(hosts, ros_env,
                                                                          tmp_path):
    from quad_rl.learning.train_config import load_train_config
    from quad_rl.learning.training import train
    config = recipe(tmp_path / 'recipe.yaml', steps=1024)
    hosts.without_multicast()  # the peers' addresses alone connect them
    servers = [serve(hosts, 0, ['/quad_0'], config, tmp_path, ros_env),
               serve(hosts, 1, ['/quad_1'], config, tmp_path, ros_env)]
    learner = subprocess.Popen(hosts.command(2, [
        'quad-rl', 'train', '--config', str(config), '--graph', 'external', '--no-record',
        '--namespaces', '/quad_0', '/quad_1', '--peers', *hosts.addresses,
        '--out', str(tmp_path / 'graph')]), env=ros_env, stdout=subprocess.PIPE,
        stderr=subprocess.PIPE, text=True)
    # Meanwhile, the same seed in process.
    twin = train(load_train_config(config, {'graph': 'in-process', 'n_envs': 2}),
                 tmp_path / 'in-process', progress=False)
    out, err = learner.communicate(timeout=120)
    assert learner.returncode == 0, err[-2000:]
    graph = json.loads(next((tmp_path / 'graph').glob('*/eval.json')).read_text())
    alone = json.loads((twin / 'eval.json').read_text())
    assert graph['train_steps'] == alone['train_steps'] == 1024
    assert [e['distance_last_5s_m'] for e in graph['episodes']] == [
        e['distance_last_5s_m'] for e in alone['episodes']]
    # The node sets ran on their hosts, the learner on its own: the steps crossed the bridge.
    assert all(node_pids(hosts, i, 'simulator') for i in (0, 1))
    assert not node_pids(hosts, 2, 'simulator')
    # serve starts a node that exits again, and stops them all on SIGINT.
    old = node_pids(hosts, 0, 'simulator')
    subprocess.run(['kill', '-9', *map(str, old)], check=True)
    wait_for(lambda: node_pids(hosts, 0, 'simulator') not in ([], old), 10,
             'serve started the simulator again',
             lambda: (tmp_path / 'serve0.txt').read_text())
    assert '/quad_0/simulator exited (status -9): starting it again' in (
        tmp_path / 'serve0.txt').read_text()
    for proc in servers:
        proc.send_signal(signal.SIGINT)
    assert [proc.wait(timeout=15) for proc in servers] == [0, 0]
    assert hosts.pids(0) == hosts.pids(1) == []


def twin_after_a_cut_short_episode() -> list:
    """What host_learner.py sees after the link comes back, from the in-process env: the
    same seed, actions and episode starts, the recipe's reward."""
    from host_learner import steps_until_done
    from quad_rl.sim.hover_env import HoverEnv, HoverTaskConfig
    from quad_rl.control.reward import RewardConfig
    reward = RewardConfig(mode='env', k_exponent=0.3)  # the recipe's
    twin = HoverEnv(HoverTaskConfig(episode_s=2.0), reward=reward)
    rng = np.random.default_rng(0)
    twin.reset(seed=1)
    steps_until_done(twin, rng, 10)
    twin.step(rng.uniform(-0.05, 0.05, 4))  # the step that was cut short
    obs, _ = twin.reset()
    record = [[obs.tolist(), None]]
    steps_until_done(twin, rng, 20, record)
    return record


@pytest.mark.slow
def test_a_hosts_link_going_down_is_named_within_2s_and_the_env_goes_on_once_it_is_back(
        hosts, ros_env, tmp_path, capfd):
    config = recipe(tmp_path / 'recipe.yaml', steps=1)
    server = serve(hosts, 0, ['/quad_0'], config, tmp_path, ros_env)
    learner = subprocess.Popen(
        hosts.command(1, [sys.executable, str(Path(__file__).with_name('host_learner.py'))]),
        env=dict(ros_env, QUAD_RL_PEERS=' '.join(hosts.addresses)), stdin=subprocess.PIPE,
        stdout=subprocess.PIPE, stderr=subprocess.PIPE, text=True)
    assert learner.stdout.readline() == 'stepping\n', learner.communicate(timeout=30)[1]
    down = time.time()
    hosts.link(0, 'down')  # mid-episode: the learner waits for its next step
    learner.stdin.write('go\n')
    learner.stdin.flush()
    wait_for(lambda: time.time() - down > 2.5, 3, 'a pause')
    hosts.link(0, 'up')
    out, err = learner.communicate(timeout=60)
    assert learner.returncode == 0, err[-3000:]
    seen = json.loads(out)
    # The step after the link went down is cut short, naming both nodes of the host.
    assert seen['lost']['truncated'] and seen['lost']['steps'] == 1
    assert sorted(seen['lost']['cut_short'].split(', ')) == ['/quad_0/reward', '/quad_0/simulator']
    quiet = [line for line in err.splitlines() if 'went quiet' in line]
    assert len(quiet) == 1 and '/quad_0/simulator' in quiet[0], err[-3000:]
    # [ERROR] [<wall time s>] [quad_0.learner]: ... (the node's log line)
    named = float(re.search(r'\[(\d+\.\d+)\]', quiet[0]).group(1))
    assert 0 < named - down < 2.0, quiet[0]
    # Back: a fresh episode runs its 20 steps in lockstep, exactly as in process (nothing
    # held up while the link was down leaks into it).
    record = seen['back'].pop('record')
    assert 'answers again' in err and seen['back'] == {
        'steps': 20, 'truncated': False, 'cut_short': None}
    assert record == twin_after_a_cut_short_episode()
    server.send_signal(signal.SIGINT)
    assert server.wait(timeout=15) == 0
    with capfd.disabled():
        print(f'\nlink down -> named in {named - down:.3f} s')
