"""Benchmark: env steps/s of 2 node sets (simulator + reward) on one host against split across
2 hosts, the learner on a third (network namespaces on a bridge, tools/hosts.sh; needs root),
and with delay added to every packet between hosts (tc netem; where the kernel has no netem,
bench/delay_relay.py, with a 0 ms row to compare against).
Interleaved rounds, medians, with the load average; a reference row runs the same 2 envs as
``--graph processes`` on this machine's own localhost.

    sudo python bench/bench_hosts.py [--steps 3000] [--rounds 3] [--delays 0.2 1]

after ``source tools/setup.sh``. Uniformly random actions: episodes crash after ~14 steps and
are reset, so resets (two service round trips) weigh in, as in bench/bench_training.py."""

from __future__ import annotations

import argparse
import contextlib
import os
import signal
import subprocess
import sys
import tempfile
import uuid
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]
HOSTS = ROOT / 'tools' / 'hosts.sh'


def learner_rate(steps: int) -> float:
    """On the learner's host: env steps/s of 2 lockstep envs over /quad_0 and /quad_1."""
    from quad_rl.processes import apply_ros_environment
    from quad_rl.ros.training_bench import env_rate
    apply_ros_environment()
    return env_rate('external' if os.environ.get('QUAD_RL_PEERS') else 'processes', 2, steps)


class Bench:
    def __init__(self, steps: int, out: Path):
        self.steps, self.out = steps, out
        self.prefix = f'b{uuid.uuid4().hex[:5]}'
        self.addresses = [self._hosts('addr', str(i)).strip() for i in range(3)]
        self.config = out / 'defaults.yaml'  # TrainConfig's defaults, as the learner's envs
        self.config.write_text('{}\n')
        self.env = dict(os.environ, QUAD_RL_PEERS=' '.join(self.addresses),
                        ROS_DOMAIN_ID=os.environ.get('ROS_DOMAIN_ID', '60'))

    def _hosts(self, *args: str) -> str:
        return subprocess.run([str(HOSTS), args[0], self.prefix, *args[1:]], check=True,
                              capture_output=True, text=True).stdout

    def up(self) -> None:
        self._hosts('up')

    def down(self) -> None:
        self._hosts('down')

    def netem_refusal(self) -> str | None:
        """Why tc netem cannot add delay here (one line), or None."""
        proc = subprocess.run([str(HOSTS), 'delay', self.prefix, '0.2'], capture_output=True,
                              text=True)
        subprocess.run([str(HOSTS), 'delay', self.prefix, '0'], capture_output=True)
        return None if proc.returncode == 0 else (proc.stderr.strip() or '?').splitlines()[-1]

    @contextlib.contextmanager
    def delayed(self, ms: float, relay: bool):
        """Every packet a host sends ``ms`` late, by netem or by bench/delay_relay.py; yields
        a list that then holds the relay's account of how late it sent the frames."""
        account = []
        if not relay:
            self._hosts('delay', f'{ms:g}')
            try:
                yield account
            finally:
                self._hosts('delay', '0')
            return
        proc = subprocess.Popen(['ip', 'netns', 'exec', f'{self.prefix}sw', sys.executable,
                                 str(ROOT / 'bench' / 'delay_relay.py'), f'{ms:g}', '3'],
                                stdout=subprocess.PIPE, text=True)
        assert proc.stdout.readline().strip() == 'ready'
        try:
            yield account
        finally:
            proc.send_signal(signal.SIGINT)
            account.append(proc.communicate(timeout=15)[0].strip())

    def _in(self, i: int, cmd: list[str]) -> list[str]:
        return ['ip', 'netns', 'exec', f'{self.prefix}{i}'] + cmd

    def rate(self, layout: dict[int, list[str]]) -> float:
        """Env steps/s with ``layout`` (host -> namespaces it serves), the learner on host 2."""
        servers = [subprocess.Popen(self._in(i, [
            'quad-rl', 'serve', '--config', str(self.config), '--namespaces', *namespaces,
            '--no-restart', '--out', str(self.out / f'serve{i}')]), env=self.env,
            stdout=subprocess.DEVNULL, start_new_session=True) for i, namespaces in layout.items()]
        try:
            return float(subprocess.run(self._in(2, [
                sys.executable, __file__, '--learner', '--steps', str(self.steps)]),
                env=self.env, check=True, capture_output=True, text=True).stdout.split()[-1])
        finally:
            for proc in servers:
                os.killpg(proc.pid, signal.SIGINT)
                proc.wait(timeout=15)


def reference_rate(steps: int) -> float:
    """The same 2 envs over graph processes on this machine's localhost (shared memory)."""
    env = {k: v for k, v in os.environ.items() if k != 'QUAD_RL_PEERS'}
    return float(subprocess.run([sys.executable, __file__, '--learner', '--steps', str(steps)],
                                env=env, check=True, capture_output=True,
                                text=True).stdout.split()[-1])


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument('--steps', type=int, default=3000, help='env steps per case')
    parser.add_argument('--rounds', type=int, default=3, help='interleaved rounds')
    parser.add_argument('--delays', type=float, nargs='*', default=[0.2, 1.0],
                        help='added one-way delays, ms (tc netem on every host)')
    parser.add_argument('--learner', action='store_true', help=argparse.SUPPRESS)
    args = parser.parse_args()
    if args.learner:
        print(learner_rate(args.steps))
        return
    import numpy as np
    with tempfile.TemporaryDirectory() as tmp:
        bench = Bench(args.steps, Path(tmp))
        one, split = {0: ['/quad_0', '/quad_1']}, {0: ['/quad_0'], 1: ['/quad_1']}
        bench.up()
        try:
            refusal = bench.netem_refusal()
            how = 'tc netem' if refusal is None else 'user-space relay'
            delays = args.delays if refusal is None else [0.0] + args.delays
            cases = [('localhost, graph processes (reference)', None, None),
                     ('both node sets on one host', one, None),
                     ('split across 2 hosts', split, None)]
            cases += [(f'split across 2 hosts, +{ms:g} ms each way ({how})', split, ms)
                      for ms in delays]
            rates = {name: [] for name, _, _ in cases}
            accounts = {name: [] for name, _, _ in cases}
            load_before = os.getloadavg()
            for _ in range(args.rounds):
                for name, layout, ms in cases:
                    if layout is None:
                        rates[name].append(reference_rate(args.steps))
                        continue
                    with (bench.delayed(ms, refusal is not None) if ms is not None
                          else contextlib.nullcontext([])) as account:
                        rates[name].append(bench.rate(layout))
                    accounts[name] += account
            load_after = os.getloadavg()
        finally:
            bench.down()
    if refusal is not None:
        print(f'tc netem refused ({refusal}): delay added by bench/delay_relay.py')
    print(f'load average {load_before[0]:.2f} before, {load_after[0]:.2f} after; '
          f'{args.rounds} interleaved rounds of {args.steps} env steps, 2 envs, medians')
    print('| case | env steps/s | min-max | vs one host |')
    print('|---|---:|---:|---:|')
    reference = np.median(rates['both node sets on one host'])
    for name, _, _ in cases:
        r = np.median(rates[name])
        print(f'| {name} | {r:.0f} | {min(rates[name]):.0f}-{max(rates[name]):.0f} | '
              f'{r / reference:.2f} |')
    for name, _, _ in cases:
        for line in accounts[name]:
            print(f'{name}: {line}')


if __name__ == '__main__':
    main()
