"""Where the package's installed files (config/, launch/) are, found without ROS: the ament
resource index under each prefix of AMENT_PREFIX_PATH marks an installed package, exactly as
ament_index_python looks it up; a source checkout falls back to its own root."""

from __future__ import annotations

import os
from pathlib import Path

PACKAGE = 'quad_rl'


def share_dir() -> Path:
    """<prefix>/share/quad_rl of the first prefix that has the package installed, or the root
    of the source tree this module lives in."""
    for prefix in os.environ.get('AMENT_PREFIX_PATH', '').split(os.pathsep):
        marker = Path(prefix) / 'share' / 'ament_index' / 'resource_index' / 'packages' / PACKAGE
        if prefix and marker.is_file():
            return Path(prefix) / 'share' / PACKAGE
    return Path(__file__).resolve().parent.parent


def config_dir() -> Path:
    """The shipped config/ folder (ROS parameter files, training recipes, studies)."""
    return share_dir() / 'config'
