"""Which address of this machine the robot's tablet can load the coach's page from.

The tablet is a separate computer: ``127.0.0.1`` there is the tablet itself. It reaches the robot's
head at :data:`HEAD_TABLET_HOST` over their private link, and the rest of the network only through
its own Wi-Fi. So the page is served on:

- the address given with ``--tablet-host``, if it is one of this machine's (a wildcard is refused:
  the tablet needs an address it can load; loopback is refused for a robot that is not on loopback);
- else, for a robot on loopback: :data:`HEAD_TABLET_HOST` when this machine is the robot's head,
  otherwise loopback (the simulated robot's tablet is this machine);
- else the local address the system routes to the robot by (a UDP ``connect``, which sends nothing).
"""
from __future__ import annotations

import contextlib
import ipaddress
import logging
import socket
import struct
from pathlib import Path

logger = logging.getLogger(__name__)

HEAD_TABLET_HOST = "198.18.0.1"
"""The robot head's address on its private link with the tablet."""
_SIOCGIFADDR = 0x8915


def _ip(text: str) -> ipaddress.IPv4Address | ipaddress.IPv6Address | None:
    try:
        return ipaddress.ip_address(text.strip("[]").split("%", 1)[0])
    except ValueError:
        return None


def resolve(host: str) -> str:
    """``host`` as an IP address (a name is looked up); OSError if it cannot be."""
    if _ip(host) is not None:
        return str(_ip(host))
    infos = socket.getaddrinfo(host, None, type=socket.SOCK_STREAM)
    if not infos:
        raise OSError(f"{host}: no address")
    return str(infos[0][4][0])


def is_loopback(host: str) -> bool:
    ip = _ip(host)
    return ip is not None and ip.is_loopback


def local_addresses() -> list[str]:
    """This machine's interface addresses (IPv4, then global and unique-local IPv6), loopback last."""
    found: list[str] = []
    with contextlib.suppress(OSError, ImportError), socket.socket(socket.AF_INET, socket.SOCK_DGRAM) as sock:
        import fcntl

        for _, name in socket.if_nameindex():
            with contextlib.suppress(OSError):
                packed = fcntl.ioctl(sock.fileno(), _SIOCGIFADDR, struct.pack("256s", name[:15].encode()))
                found.append(socket.inet_ntoa(packed[20:24]))
    with contextlib.suppress(OSError):
        for line in Path("/proc/net/if_inet6").read_text().splitlines():
            ip = ipaddress.IPv6Address(int(line.split()[0], 16))
            if not ip.is_link_local:
                found.append(ip.compressed)
    unique = list(dict.fromkeys(found))
    return sorted(unique, key=lambda a: (is_loopback(a), ":" in a))


def is_local(host: str) -> bool:
    """Whether ``host`` is an address of this machine (it can be bound)."""
    ip = _ip(host)
    if ip is None or ip.is_unspecified:
        return False
    family = socket.AF_INET6 if ip.version == 6 else socket.AF_INET
    try:
        with socket.socket(family, socket.SOCK_STREAM) as sock:
            sock.bind((str(ip), 0))
    except OSError:
        return False
    return True


def route_to(host: str) -> str:
    """The local address this machine would use to reach ``host`` (nothing is sent)."""
    address = resolve(host)
    family = socket.AF_INET6 if ":" in address else socket.AF_INET
    with socket.socket(family, socket.SOCK_DGRAM) as sock:
        sock.connect((address, 9))  # UDP: picks the route and source address, sends no packet
        return str(sock.getsockname()[0])


def tablet_host(robot_host: str, requested: str | None = None) -> str:
    """The address to serve the tablet page on for the robot at ``robot_host``; ValueError says why not
    and what to pass instead."""
    try:
        robot = resolve(robot_host)
    except OSError as exc:
        raise ValueError(f"robot host {robot_host!r} cannot be resolved: {exc}") from None
    robot_local = is_loopback(robot)
    if requested is None:
        if robot_local:
            return HEAD_TABLET_HOST if is_local(HEAD_TABLET_HOST) else "127.0.0.1"
        try:
            return route_to(robot)
        except OSError as exc:
            raise ValueError(f"no route from this machine to the robot at {robot_host} ({exc}); "
                             f"pass --tablet-host with this machine's address on the robot's network") from None
    ip = _ip(requested)
    if ip is None:
        with contextlib.suppress(OSError):
            ip = _ip(resolve(requested))
    usable = ", ".join(a for a in local_addresses() if robot_local or not is_loopback(a)) or "none found"
    if ip is not None and ip.is_unspecified:
        raise ValueError(f"--tablet-host {requested}: the tablet needs an address it can load, not a wildcard; "
                         f"pass one of this machine's addresses ({usable})")
    if ip is not None and ip.is_loopback and not robot_local:
        suggestion = ""
        with contextlib.suppress(OSError):
            suggestion = f" (the one facing it is {route_to(robot)})"
        raise ValueError(f"--tablet-host {requested}: the robot at {robot_host} is another machine, for its tablet "
                         f"{requested} is the tablet itself; pass this machine's address on the robot's network"
                         f"{suggestion}, or leave --tablet-host out")
    if ip is None or not is_local(str(ip)):
        raise ValueError(f"--tablet-host {requested} is not an address of this machine; it could use: {usable}")
    return str(ip)
