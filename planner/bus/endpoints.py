"""Zenoh endpoints: the default, a locator's syntax and host, and who can reach it.

:data:`DEFAULT_ENDPOINT` (``tcp/127.0.0.1:7447``) is where a planner listens and a
monitor connects unless told otherwise (:class:`planner.bus.config.BusConfig`);
:func:`check_endpoint` checks a locator (``PROTO/HOST:PORT``), :func:`endpoint_host`
splits one, :func:`is_loopback_endpoint` says whether only this machine reaches it (a
planner without users may listen nowhere else), and :func:`free_local_endpoint` gives
a loopback endpoint on a port free right now (rehearsals, tests).
"""

from __future__ import annotations

import ipaddress
import re
import socket

from planner.bus.errors import BusConfigError

DEFAULT_PORT = 7447
DEFAULT_ENDPOINT = f"tcp/127.0.0.1:{DEFAULT_PORT}"

_ENDPOINT = re.compile(r"^[a-z][a-z0-9\-]*/\S+$")

def check_endpoint(endpoint: str) -> str:
    """Return ``endpoint`` if it looks like a Zenoh locator (``tcp/HOST:PORT``), else raise."""
    if not isinstance(endpoint, str) or not _ENDPOINT.match(endpoint):
        hint = f" (did you mean tcp/{endpoint}?)" if isinstance(endpoint, str) and \
            re.match(r"^\S+:\d+$", endpoint) else ""
        raise BusConfigError(f"invalid Zenoh endpoint {endpoint!r}: expected PROTO/HOST:PORT, "
                             f"e.g. {DEFAULT_ENDPOINT}{hint}")
    return endpoint


def endpoint_host(endpoint: str) -> tuple[str, str, int | None]:
    """``(protocol, host, port)`` of a locator (``port`` None when it has none)."""
    proto, _, rest = endpoint.partition("/")
    rest = rest.split("#", 1)[0].split("?", 1)[0]
    if rest.startswith("["):
        host, _, tail = rest[1:].partition("]")
        port_text = tail[1:] if tail.startswith(":") else ""
    else:
        host, _, port_text = rest.rpartition(":")
        if not host:
            host, port_text = rest, ""
    return proto, host, int(port_text) if port_text.isdigit() else None


def is_loopback_endpoint(endpoint: str) -> bool:
    """Whether only this machine can reach ``endpoint`` (127.0.0.0/8, ::1, localhost,
    a unix socket)."""
    proto, host, _port = endpoint_host(endpoint)
    return proto.startswith("unixsock") or is_loopback_host(host)


def is_loopback_host(host: str) -> bool:
    """Whether ``host`` (an address or ``localhost``) names this machine only."""
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def free_local_endpoint() -> str:
    """``tcp/127.0.0.1:PORT`` for a port free right now (Zenoh does not report port 0's)."""
    with socket.socket(socket.AF_INET, socket.SOCK_STREAM) as s:
        s.bind(("127.0.0.1", 0))
        return f"tcp/127.0.0.1:{s.getsockname()[1]}"
