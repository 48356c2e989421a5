""""Address already in use", said as one line that names the port, what holds it and what to
do.

The sockets are bound deep inside the simulators and proxies, whose ``OSError`` says only
``[Errno 98] Address already in use``. The command that asked for the ports knows which ones it
asked for: :func:`in_use_error` finds which of them is taken (by trying to bind it again, the
failed attempt having closed its sockets) and, on Linux, which process holds it (``/proc``).

Standard library only.
"""

from __future__ import annotations

import contextlib
import errno
import os
import socket
from collections.abc import Iterable
from pathlib import Path

from gcs.cli.common import UserError

__all__ = ["in_use_error", "is_in_use", "port_owner", "taken"]


def is_in_use(exc: BaseException) -> bool:
    """Whether ``exc`` is an "address already in use" error."""
    if isinstance(exc, OSError) and exc.errno == errno.EADDRINUSE:
        return True
    return isinstance(exc, OSError) and "address already in use" in str(exc).lower()


def taken(kind: str, host: str, ports: Iterable[int]) -> list[int]:
    """Those of ``ports`` (``kind`` "udp" or "tcp") that cannot be bound on ``host`` now."""
    out = []
    for port in ports:
        if port <= 0:
            continue
        sock = socket.socket(socket.AF_INET, socket.SOCK_DGRAM if kind == "udp"
                             else socket.SOCK_STREAM)
        try:
            if kind == "tcp":  # as asyncio's servers do: TIME_WAIT is not "in use"
                sock.setsockopt(socket.SOL_SOCKET, socket.SO_REUSEADDR, 1)
            sock.bind((host, port))
        except OSError as exc:
            if exc.errno == errno.EADDRINUSE:
                out.append(port)
        finally:
            sock.close()
    return out


def _socket_inodes(kind: str, port: int) -> set[str]:
    inodes: set[str] = set()
    for table in (f"/proc/net/{kind}", f"/proc/net/{kind}6"):
        with contextlib.suppress(OSError):
            for line in Path(table).read_text().splitlines()[1:]:
                cols = line.split()
                if len(cols) > 9 and int(cols[1].rsplit(":", 1)[1], 16) == port:
                    if kind == "tcp" and cols[3] != "0A":  # LISTEN only
                        continue
                    inodes.add(cols[9])
    return inodes


def port_owner(kind: str, port: int) -> str | None:
    """``"pid 1234: gcs sim -n 3"`` for the process holding ``port`` (Linux, a process of this
    user), or None when it cannot be found."""
    inodes = _socket_inodes(kind, port) - {"0"}
    if not inodes:
        return None
    links = {f"socket:[{i}]" for i in inodes}
    with contextlib.suppress(OSError):
        for pid in os.listdir("/proc"):
            if not pid.isdigit():
                continue
            with contextlib.suppress(OSError):
                for fd in os.listdir(f"/proc/{pid}/fd"):
                    with contextlib.suppress(OSError):
                        if os.readlink(f"/proc/{pid}/fd/{fd}") in links:
                            return f"pid {pid}: {_command(pid)}"
    return None


def _command(pid: str) -> str:
    """The process's command line, with its interpreter and its paths' folders left out
    (``gcs sim -n 3``, not ``/work/.venv/bin/python /work/.venv/bin/gcs sim -n 3``)."""
    try:
        argv = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
    except OSError:
        return "?"
    words = [a.decode(errors="replace") for a in argv if a]
    if len(words) > 1 and os.path.basename(words[0]).startswith("python"):
        words = words[1:]
    if words:
        words[0] = os.path.basename(words[0])
    text = " ".join(words)
    return text if len(text) <= 80 else text[:77] + "..."


def in_use_error(exc: BaseException, kind: str, host: str, ports: Iterable[int],
                 what: str, hint: str) -> UserError | None:
    """The one line for an "address already in use" ``exc`` raised while opening ``ports``
    (``what``: whose ports, e.g. "the simulated vehicles'"), or None if ``exc`` is another
    error. ``hint`` is the option that moves them (e.g. "--local-port")."""
    if not is_in_use(exc):
        return None
    busy = taken(kind, host, ports)
    if not busy:
        return UserError(f"{what} {kind.upper()} ports on {host} are already in use (another "
                         f"process took one); stop it or move them with {hint}")
    port = busy[0]
    owner = port_owner(kind, port)
    by = f" by {owner}" if owner else ""
    return UserError(f"{kind.upper()} port {host}:{port} ({what}) is already in use{by}; stop "
                     f"that process or choose other ports with {hint}")
