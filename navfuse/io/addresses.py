"""Destinations navfuse sends to (ODOMETRY, KLV, MPEG-TS), their host names resolved once, before sending starts.

pymavlink's ``udpout:HOST:PORT`` and a plain ``sendto((HOST, PORT))`` look the
name up again on every datagram: a slow or failing resolver would then stall
the event loop at every pose. :func:`numeric_url` resolves the name once and
gives the same URL with the address in its place; ``serve`` calls it in a
worker thread, off the event loop. :class:`ByteSink` sends bytes to
``udp://HOST:PORT`` (resolved once) or writes them to a file.
"""
from __future__ import annotations

import ipaddress
import re
import socket
from pathlib import Path
from typing import Optional
from urllib.parse import urlparse

# udpout:HOST:PORT (pymavlink) or udp://HOST:PORT (KLV); HOST may be [v6]
_URL = re.compile(r"^(?P<scheme>[a-z]+)(?P<sep>:(?://)?)(?P<host>\[[^\]]*\]|[^:/]+):(?P<port>\d+)(?P<rest>.*)$")


def numeric_url(url: str) -> str:
    """``url`` with its host name replaced by the address it resolves to; unchanged when the host is
    already an address or the URL names no host (a serial device, a file). ValueError naming the host if
    it does not resolve."""
    m = _URL.match(url)
    if m is None:
        return url
    host = m["host"].strip("[]")
    try:
        ipaddress.ip_address(host)
        return url
    except ValueError:
        pass
    try:
        infos = socket.getaddrinfo(host, int(m["port"]), type=socket.SOCK_DGRAM)
    except (socket.gaierror, UnicodeError) as e:
        raise ValueError(f"{url}: the host {host!r} does not resolve ({e})") from None
    addrs = [i[4][0] for i in infos if i[0] == socket.AF_INET] or [i[4][0] for i in infos]
    addr = addrs[0] if ":" not in addrs[0] else f"[{addrs[0]}]"
    return f"{m['scheme']}{m['sep']}{addr}:{m['port']}{m['rest']}"


class ByteSink:
    """Bytes to ``udp://HOST:PORT`` or to a file (created, parents too).

    Over UDP each :meth:`send` is one datagram, or, with ``datagram`` set, as
    many datagrams of at most that many bytes as it takes (MPEG-TS goes as 7
    packets of 188 bytes, 1316, under any Ethernet MTU). ValueError naming the
    target when it is a malformed URL or its host does not resolve.
    """

    def __init__(self, target: str, datagram: Optional[int] = None):
        self.target = target
        self.sent = 0
        self._datagram = datagram
        u = urlparse(target)
        if u.scheme == "udp":
            try:
                port = u.port
            except ValueError:
                port = None
            if not u.hostname or not port:
                raise ValueError(f"{target}: expected udp://HOST:PORT")
            self._addr = (urlparse(numeric_url(target)).hostname, port)  # looked up once, not per datagram
            self._sock = socket.socket(socket.AF_INET6 if ":" in self._addr[0] else socket.AF_INET, socket.SOCK_DGRAM)
            self._file = None
        else:
            Path(target).parent.mkdir(parents=True, exist_ok=True)
            self._sock = None
            self._file = open(target, "wb")

    def send(self, data: bytes) -> None:
        """One item (a KLV packet, a stretch of TS): counted once, however many datagrams it takes."""
        if self._file is not None:
            self._file.write(data)
        else:
            step = self._datagram or max(len(data), 1)
            for k in range(0, len(data), step):
                self._sock.sendto(data[k:k + step], self._addr)
        self.sent += 1

    def close(self) -> None:
        if self._sock is not None:
            self._sock.close()
        if self._file is not None:
            self._file.close()

    def remove(self) -> None:
        """Remove a file target (after :meth:`close`; nothing for UDP)."""
        if self._file is not None:
            Path(self.target).unlink(missing_ok=True)
