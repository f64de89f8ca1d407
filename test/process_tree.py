"""Process-tree helpers for the tests that start `quad-rl train` and signal or kill parts of
it: the descendants of a process, what each runs, whether it is alive, and a run started
and waited for until learning has begun."""

from __future__ import annotations

import os
import subprocess
import time
from pathlib import Path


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


def start_training(cmd: list[str], env: dict, out: Path, settle_s: float) -> subprocess.Popen:
    """Start `quad-rl train` in a session of its own and return once learning has begun (SB3
    makes the TensorBoard run folder then) and ``settle_s`` more have passed; the caller
    kills the session if the test fails."""
    proc = subprocess.Popen(cmd, env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE,
                            text=True, start_new_session=True)
    deadline = time.monotonic() + 60
    while not list(out.glob('*/tb/run_*')) and time.monotonic() < deadline:
        if proc.poll() is not None:
            break
        time.sleep(0.2)
    time.sleep(settle_s)
    if proc.poll() is not None:
        raise AssertionError(f'training ended before it was disturbed: {proc.communicate()[1]}')
    return proc
