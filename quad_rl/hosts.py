"""Crossing hosts, ROS-free: the one explicit switch (``QUAD_RL_PEERS``, or ``--peers`` of
``quad-rl serve`` and ``quad-rl train``) that takes the processes quad_rl starts off
localhost, and the Fast DDS profile it gives them (config/fastdds_hosts.xml.in filled in with
the peers' addresses). Without it everything stays on LOCALHOST."""

from __future__ import annotations

import hashlib
import ipaddress
import os
import tempfile
from pathlib import Path

from quad_rl.config import ConfigError
from quad_rl.files import write_atomically
from quad_rl.paths import config_dir

PEERS_VARIABLE = 'QUAD_RL_PEERS'


def peer_addresses(text: str) -> list[str]:
    """The IPv4 addresses in ``text`` (separated by spaces or commas), in order, once each."""
    peers = []
    for word in text.replace(',', ' ').split():
        try:
            address = str(ipaddress.IPv4Address(word))
        except ValueError:
            raise ConfigError(f'{PEERS_VARIABLE}: {word!r} is invalid: expected the IPv4 '
                              'address of a host, e.g. 192.168.1.20') from None
        if address not in peers:
            peers.append(address)
    return peers


def configured_peers() -> list[str]:
    """The peers this process was told to cross to (``QUAD_RL_PEERS``); empty: localhost."""
    return peer_addresses(os.environ.get(PEERS_VARIABLE, ''))


def hosts_profile(peers: list[str]) -> Path:
    """The Fast DDS profile for ``peers`` (plus 127.0.0.1, for this host's own processes when
    the network carries no multicast): written once per set of peers to the temporary folder
    and returned."""
    locators = '\n'.join(f'          <locator><udpv4><address>{a}</address></udpv4></locator>'
                         for a in ['127.0.0.1'] + [p for p in peers if p != '127.0.0.1'])
    text = (config_dir() / 'fastdds_hosts.xml.in').read_text().replace('@PEERS@', locators)
    digest = hashlib.sha256(text.encode()).hexdigest()[:16]
    path = Path(tempfile.gettempdir()) / f'quad_rl-fastdds-hosts-{digest}.xml'
    if not path.exists():
        write_atomically(path, lambda tmp: tmp.write_text(text))
    return path
