"""Which hosts are loopback: the monitor listens, and answers, only there."""

from __future__ import annotations

import ipaddress


def loopback_host(host: str) -> bool:
    """``localhost``, or an address in 127.0.0.0/8 or ``::1`` (brackets allowed)."""
    host = host.strip("[]")
    if host == "localhost":
        return True
    try:
        return ipaddress.ip_address(host).is_loopback
    except ValueError:
        return False


def host_name(header: str) -> str:
    """The host of an HTTP ``Host`` header, its port removed (``[::1]:8765`` → ``[::1]``)."""
    if header.startswith("["):
        return header[:header.find("]") + 1]
    return header.rsplit(":", 1)[0] if header.count(":") == 1 else header
