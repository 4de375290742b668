"""Who may use the live feed: the token, the page's origin, the host it asked for.

Pure checks on what a request carries, so that each can be tested alone:

* **Token** (:func:`presented_token`, :func:`token_matches`): a client shows
  it as ``?token=`` in the URL (what a browser page can do), as
  ``Authorization: Bearer TOKEN`` (any other client), or, on the WebSocket, as
  a first message ``{"type": "auth", "token": ...}``. It is compared in
  constant time (:func:`hmac.compare_digest`), so the time of a refusal says
  nothing about how much of a guess was right. A token shorter than
  :data:`MIN_TOKEN_CHARS` is refused at start-up (:func:`check_token`).
* **Host** (:func:`host_allowed`): bound to loopback, the ``Host`` header must
  name loopback too. A page on another site whose name the attacker points at
  127.0.0.1 (DNS rebinding) sends its own name as the Host, and is refused.
* **Origin** (:func:`origin_allowed`): a browser names the page that opens a
  connection in ``Origin``. Allowed: no Origin (not a browser; the token is the
  guard of a network bind), the same origin as the request's Host (our own
  page), or one the user allowed (``--allow-origin``). Any other page, such as
  one on the internet probing a loopback feed, is refused.
"""
from __future__ import annotations

import hmac
import json
from typing import Iterable, Optional
from urllib.parse import parse_qs, urlparse

LOOPBACK = ("127.0.0.1", "localhost", "::1")
MIN_TOKEN_CHARS = 16
AUTH_WAIT_S = 5.0  # a WebSocket without a token in its URL or headers has this long to send it


class AccessError(ValueError):
    pass


def check_token(token: Optional[str]) -> None:
    """A usable token, or AccessError saying why not (None: no token, allowed on loopback)."""
    if token is None:
        return
    if len(token) < MIN_TOKEN_CHARS:
        raise AccessError(f"the token has {len(token)} characters: expected at least {MIN_TOKEN_CHARS} "
                          f"(e.g. python -c 'import secrets; print(secrets.token_urlsafe(24))')")
    if any(ch.isspace() or not ch.isprintable() for ch in token):
        raise AccessError("the token holds spaces or control characters: expected printable characters only")


def presented_token(path: str, headers) -> Optional[str]:
    """The token a request shows: ``Authorization: Bearer T`` first, else ``?token=T``; None without one."""
    auth = headers.get("Authorization") if headers is not None else None
    if auth:
        scheme, _, value = auth.partition(" ")
        if scheme.lower() == "bearer" and value.strip():
            return value.strip()
    values = parse_qs(urlparse(path).query).get("token")
    return values[0] if values else None


def token_matches(presented: Optional[str], token: str) -> bool:
    """``presented == token``, in time that does not depend on where they differ."""
    if presented is None:
        return False
    return hmac.compare_digest(presented.encode("utf-8", "surrogatepass"), token.encode("utf-8"))


def token_of_message(text) -> Optional[str]:
    """The token of a first message ``{"type": "auth", "token": "..."}``; None for anything else."""
    if not isinstance(text, str) or len(text) > 4096:
        return None
    try:
        m = json.loads(text)
    except ValueError:
        return None
    if isinstance(m, dict) and m.get("type") == "auth" and isinstance(m.get("token"), str):
        return m["token"]
    return None


def _hostname(netloc: str) -> str:
    """The host part of ``host[:port]`` or ``[v6]:port``, lower case."""
    netloc = netloc.strip().lower()
    if netloc.startswith("["):
        return netloc[1:netloc.find("]")] if "]" in netloc else netloc
    return netloc.rsplit(":", 1)[0] if netloc.count(":") == 1 else netloc


def is_loopback(bind: str) -> bool:
    return bind in LOOPBACK or bind.startswith("127.")


def host_allowed(host_header: Optional[str], bind: str) -> bool:
    """Bound to loopback: the Host header names a loopback address (or is absent, as HTTP/1.0 allows).
    Bound to the network: any host (the token guards it)."""
    if not is_loopback(bind) or host_header is None:
        return True
    name = _hostname(host_header)
    return name in LOOPBACK or name.startswith("127.")


def origin_allowed(origin: Optional[str], host_header: Optional[str], allowed: Iterable[str] = ()) -> bool:
    """A request from no browser page, from our own page (same scheme-less host:port as Host), or from an
    origin the user allowed (``*``: any)."""
    if origin is None:
        return True
    allowed = tuple(allowed)
    if "*" in allowed or origin.rstrip("/").lower() in (a.rstrip("/").lower() for a in allowed):
        return True
    u = urlparse(origin)
    if u.scheme not in ("http", "https") or not u.netloc or host_header is None:
        return False  # "null" (a file:// page, a sandbox), or no Host to be the same as
    return u.netloc.lower() == host_header.strip().lower()
