"""Style gate, as ament_flake8 runs it for ROS packages: max line length 99."""

import subprocess
import sys
from pathlib import Path

ROOT = Path(__file__).resolve().parents[1]


def test_flake8_is_clean():
    proc = subprocess.run([sys.executable, '-m', 'flake8', '--max-line-length', '99',
                           'quad_rl', 'test', 'bench', 'setup.py'],
                          cwd=ROOT, capture_output=True, text=True)
    assert proc.returncode == 0, proc.stdout + proc.stderr
