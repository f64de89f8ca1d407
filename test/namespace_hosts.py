"""Hosts a test can run on, on this machine: network namespaces joined by a bridge
(tools/hosts.sh), each with its own loopback and address; whatever runs in them is killed and
they are deleted when the test ends, failed or not."""

from __future__ import annotations

import contextlib
import os
import shutil
import signal
import subprocess
import uuid
from pathlib import Path

import pytest

SCRIPT = Path(__file__).resolve().parents[1] / 'tools' / 'hosts.sh'


class Hosts:
    """``names[i]`` is host i's namespace, ``addresses[i]`` its address on the bridge."""

    def __init__(self, prefix: str, n: int):
        self.prefix, self.n = prefix, n
        self.names = [f'{prefix}{i}' for i in range(n)]
        self.addresses = [self._script('addr', str(i)).strip() for i in range(n)]

    def _script(self, *args: str) -> str:
        return subprocess.run([str(SCRIPT), args[0], self.prefix, *args[1:]], check=True,
                              capture_output=True, text=True).stdout

    def command(self, i: int, cmd: list[str]) -> list[str]:
        """``cmd`` run on host i."""
        return ['ip', 'netns', 'exec', self.names[i]] + list(cmd)

    def link(self, i: int, state: str) -> None:
        """Take host i's link to the bridge 'down' or 'up'."""
        self._script('link', str(i), state)

    def without_multicast(self) -> None:
        """No multicast between the hosts (as on many real networks): DDS discovery then
        needs the unicast peers of the hosts profile."""
        self._script('multicast', 'off', str(self.n))

    def pids(self, i: int) -> list[int]:
        """The processes running on host i."""
        out = subprocess.run(['ip', 'netns', 'pids', self.names[i]], capture_output=True,
                             text=True).stdout
        return [int(p) for p in out.split()]

    def kill_all(self) -> None:
        for i in range(self.n):
            for pid in self.pids(i):
                with contextlib.suppress(ProcessLookupError):
                    os.kill(pid, signal.SIGKILL)


def skip_unless_possible() -> None:
    """pytest.skip, with the one-line reason, where namespace hosts cannot be made."""
    if shutil.which('ip') is None:
        pytest.skip('namespace hosts: no ip command (apt-get install iproute2)')
    if os.geteuid() != 0:
        pytest.skip('namespace hosts: network namespaces need root')


@contextlib.contextmanager
def namespace_hosts(n: int = 3):
    """``n`` hosts (a :class:`Hosts`); pytest.skip with the reason where the kernel or the
    tools refuse them."""
    skip_unless_possible()
    prefix = f'q{uuid.uuid4().hex[:6]}'
    made = subprocess.run([str(SCRIPT), 'up', prefix, str(n)], capture_output=True, text=True)
    if made.returncode != 0:
        why = (made.stderr.strip() or f'status {made.returncode}').splitlines()[0]
        pytest.skip(f'namespace hosts refused here: {why}')
    hosts = None
    try:
        hosts = Hosts(prefix, n)
        yield hosts
    finally:
        if hosts is not None:
            hosts.kill_all()
        subprocess.run([str(SCRIPT), 'down', prefix, str(n)], capture_output=True)
