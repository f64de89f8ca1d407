"""A minimal client of the Foxglove WebSocket protocol (RFC 6455 framing over a plain
socket), enough to list a server's channels, subscribe and read the messages it sends."""

from __future__ import annotations

import base64
import json
import os
import socket
import struct

SUBPROTOCOLS = 'foxglove.sdk.v1, foxglove.websocket.v1'


class FoxgloveClient:
    def __init__(self, host: str, port: int, timeout_s: float = 5.0):
        self.sock = socket.create_connection((host, port), timeout=timeout_s)
        key = base64.b64encode(os.urandom(16)).decode()
        self.sock.sendall((f'GET / HTTP/1.1\r\nHost: {host}:{port}\r\nUpgrade: websocket\r\n'
                           f'Connection: Upgrade\r\nSec-WebSocket-Key: {key}\r\n'
                           f'Sec-WebSocket-Version: 13\r\nSec-WebSocket-Protocol: '
                           f'{SUBPROTOCOLS}\r\n\r\n').encode())
        head = b''
        while b'\r\n\r\n' not in head:
            chunk = self.sock.recv(4096)
            if not chunk:
                raise ConnectionError('the server closed the handshake')
            head += chunk
        head, self._buf = head.split(b'\r\n\r\n', 1)
        status = head.split(b'\r\n', 1)[0]
        if b' 101 ' not in status:
            raise ConnectionError(f'handshake refused: {status!r}')
        self.channels: dict[int, dict] = {}

    def _read(self, n: int) -> bytes:
        while len(self._buf) < n:
            chunk = self.sock.recv(65536)
            if not chunk:
                raise ConnectionError('the server closed the connection')
            self._buf += chunk
        out, self._buf = self._buf[:n], self._buf[n:]
        return out

    def frame(self) -> tuple[int, bytes]:
        """(opcode, payload) of the next whole message."""
        b0, b1 = self._read(2)
        n = b1 & 0x7F
        if n == 126:
            n = struct.unpack('>H', self._read(2))[0]
        elif n == 127:
            n = struct.unpack('>Q', self._read(8))[0]
        payload = self._read(n)
        return b0 & 0x0F, payload

    def send_json(self, value: dict) -> None:
        data, mask = json.dumps(value).encode(), os.urandom(4)
        n = len(data)
        head = bytes([0x81]) + (bytes([0x80 | n]) if n < 126 else
                                bytes([0x80 | 126]) + struct.pack('>H', n))
        self.sock.sendall(head + mask + bytes(b ^ mask[i % 4] for i, b in enumerate(data)))

    def next_message(self):
        """The next server message: ('json', dict) for text, ('data', (subscription, log
        time ns, payload)) for a binary message-data frame, ('binary', bytes) otherwise."""
        while True:
            opcode, payload = self.frame()
            if opcode == 1:
                msg = json.loads(payload)
                if msg.get('op') == 'advertise':
                    self.channels.update({c['id']: c for c in msg['channels']})
                return 'json', msg
            if opcode == 2:
                if payload[0] == 1:
                    sub, log_time = struct.unpack_from('<IQ', payload, 1)
                    return 'data', (sub, log_time, payload[13:])
                return 'binary', payload
            if opcode == 8:
                raise ConnectionError('the server closed the connection')

    def subscribe(self, topics: list[str]) -> dict[int, str]:
        """Subscribe to the advertised channels of ``topics``: subscription id -> topic."""
        ids = {c['topic']: cid for cid, c in self.channels.items()}
        subs = {i + 1: t for i, t in enumerate(topics)}
        self.send_json({'op': 'subscribe', 'subscriptions': [
            {'id': i, 'channelId': ids[t]} for i, t in subs.items()]})
        return subs

    def close(self) -> None:
        self.sock.close()
