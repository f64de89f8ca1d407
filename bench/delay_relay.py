"""A user-space stand-in for tc netem, for kernels without sch_netem: between each namespace
host of tools/hosts.sh and the bridge, a relay that holds every frame the host sends for
DELAY_MS before passing it on (frames to the host pass at once), so each packet between two
hosts arrives DELAY_MS late, as with netem on every host's eth0. Python forwards each frame
(tens of microseconds, CPU on the same cores): compare against a relay with 0 ms, not against
the plain bridge. Run in the bridge's namespace; SIGINT/SIGTERM restore the plain bridge and
print how late the frames actually went out.

    ip netns exec PREFIXsw python bench/delay_relay.py DELAY_MS N"""

from __future__ import annotations

import heapq
import select
import signal
import socket
import subprocess
import sys
import time

ETH_P_ALL = 3


def ip(*args: str) -> None:
    subprocess.run(['ip', *args], check=True)


def raw_socket(ifname: str) -> socket.socket:
    s = socket.socket(socket.AF_PACKET, socket.SOCK_RAW, socket.htons(ETH_P_ALL))
    s.bind((ifname, 0))
    s.setblocking(False)
    return s


def without_udp_checksum(frame: bytes) -> bytes:
    """The frame with its IPv4 UDP checksum cleared (0: none, which IPv4 allows). A veth
    leaves the checksum to be completed by the hardware (offload), and a frame passed on by a
    packet socket never is, so the receiver would drop it."""
    if (len(frame) >= 42 and frame[12:14] == b'\x08\x00' and frame[23] == 17
            and int.from_bytes(frame[20:22], 'big') & 0x1FFF == 0):  # UDP, first fragment
        at = 14 + (frame[14] & 0x0F) * 4 + 6
        return frame[:at] + b'\0\0' + frame[at + 2:]
    return frame


def main() -> None:
    delay_s, n = float(sys.argv[1]) / 1000, int(sys.argv[2])
    # p<i> (the host's link) leaves the bridge; the relay joins it to q<i>, which takes its
    # place, through r<i> (q<i>'s veth peer).
    for i in range(n):
        ip('link', 'set', f'p{i}', 'nomaster')
        ip('link', 'add', f'q{i}', 'type', 'veth', 'peer', 'name', f'r{i}')
        ip('link', 'set', f'q{i}', 'master', 'br0', 'up')
        ip('link', 'set', f'r{i}', 'up')
    host = {raw_socket(f'p{i}'): raw_socket(f'r{i}') for i in range(n)}
    bridge = {b: h for h, b in host.items()}
    stop = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        signal.signal(sig, lambda *_: stop.append(True))
    print('ready', flush=True)
    queue: list = []  # (due, seq, socket, frame)
    seq, late = 0, []
    try:
        while not stop:
            timeout = max(0.0, queue[0][0] - time.monotonic()) if queue else 0.2
            try:
                ready, _, _ = select.select(list(host) + list(bridge), [], [], timeout)
            except InterruptedError:
                continue
            for s in ready:
                while True:
                    try:
                        frame, address = s.recvfrom(65536)
                    except BlockingIOError:
                        break
                    if address[2] == socket.PACKET_OUTGOING:
                        continue  # what this relay sent out
                    if s in host:  # from the host: held for the delay
                        seq += 1
                        heapq.heappush(queue, (time.monotonic() + delay_s, seq, host[s],
                                               without_udp_checksum(frame)))
                    else:  # to the host: at once
                        bridge[s].send(frame)
            now = time.monotonic()
            while queue and queue[0][0] <= now:
                due, _, out, frame = heapq.heappop(queue)
                out.send(frame)
                late.append(now - due)
    finally:
        for i in range(n):
            subprocess.run(['ip', 'link', 'del', f'q{i}'], capture_output=True)
            subprocess.run(['ip', 'link', 'set', f'p{i}', 'master', 'br0'], capture_output=True)
        if late:
            late.sort()
            print(f'{len(late)} frames held; sent {1000 * sum(late) / len(late):.3f} ms late on '
                  f'average, median {1000 * late[len(late) // 2]:.3f} ms', flush=True)


if __name__ == '__main__':
    main()
