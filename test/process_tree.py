"""Process-tree helpers for the tests that start `quad-rl train` and signal or kill parts of
it: the descendants of a process, what each runs, whether it is alive, and a run started
and waited for until it is stepping."""

from __future__ import annotations

import os
import signal
import subprocess
from pathlib import Path

from waits import recorded_counts, wait_for


def descendants(pid: int) -> list[int]:
    out = subprocess.run(['ps', '-o', 'pid=', '--ppid', str(pid)], capture_output=True,
                         text=True).stdout.split()
    return [int(p) for p in out] + [d for p in out for d in descendants(int(p))]


def cmdline(pid: int) -> str:
    try:
        return Path(f'/proc/{pid}/cmdline').read_text()
    except OSError:
        return ''


def script_name(pid: int) -> str:
    """The node executable a process runs (a console script: python <script>)."""
    argv = [a for a in cmdline(pid).split('\0') if a]
    return next((Path(a).name for a in argv if '/lib/quad_rl/' in a), Path(argv[0]).name)


def environ(pid: int) -> dict[str, str]:
    raw = Path(f'/proc/{pid}/environ').read_bytes().decode(errors='replace')
    return dict(item.split('=', 1) for item in raw.split('\0') if '=' in item)


def alive(pid: int) -> bool:
    """Running (a zombie or a vanished process is not)."""
    try:
        os.kill(pid, 0)
    except ProcessLookupError:
        return False
    stat = Path(f'/proc/{pid}/stat')
    state = stat.read_text().split()[2] if stat.exists() else 'X'
    return state not in ('Z', 'X')


def start_training(cmd: list[str], env: dict, out: Path, states: int = 10) -> subprocess.Popen:
    """Start `quad-rl train` (graph processes, recorded) in a session of its own and return
    once its bag holds ``states`` states of its first env, so that what the caller does next
    lands mid-training; the caller kills the session if the test fails."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)

    def stepped() -> int:
        return max([recorded_counts(bag)['/quad_0/odom'] for bag in out.glob('*/bags/*')],
                   default=0)
    try:
        wait_for(lambda: proc.poll() is not None or stepped() >= states, 120,
                 f'training did not record {states} states', lambda: f'{stepped()} recorded')
    except AssertionError:
        os.killpg(proc.pid, signal.SIGKILL)
        proc.wait()
        raise
    if proc.poll() is not None:
        raise AssertionError(f'training ended before it was disturbed: {proc.communicate()[1]}')
    return proc
