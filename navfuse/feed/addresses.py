"""Destinations the feed sends to (ODOMETRY, KLV), their host names resolved once, before the feed starts.

pymavlink's ``udpout:HOST:PORT`` and a plain ``sendto((HOST, PORT))`` look the
name up again on every datagram: a slow or failing resolver would then stall
the event loop at every pose. :func:`numeric_url` resolves the name once and
gives the same URL with the address in its place; ``serve`` calls it in a
worker thread, off the event loop.
"""
from __future__ import annotations

import ipaddress
import re
import socket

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
