"""cflib's link drivers, initialised once per process.

What we found in cflib 0.1.34 (``cflib/crtp/__init__.py``, ``udpdriver.py``), and what the link
does about it (cflib itself is never modified):

- ``cflib.crtp.init_drivers()`` always adds the UDP driver (no ``enable_debug_driver``-style flag
  is needed; that flag only logs "no longer supported"). It *appends* to a module-level driver
  list on every call, so we call it only when that list is empty.
- The UDP driver: one datagram per CRTP packet (header byte + payload, no checksum, no connect
  handshake); ``scan_interface`` probes 127.0.0.1 (``SCAN_ADDRESS``) ports 19850..19859 with one
  null byte ``0xFF``, 0.1 s each.
- It sets ``needs_resending = False``: cflib never re-sends a TOC or parameter request over UDP, so
  one lost datagram stalls a connection for ever (there is no timeout in cflib) -> the link puts a
  timeout around connecting.
- It never notices a peer that falls silent (only ICMP "port unreachable" raises a link error) ->
  the link runs its own loss watchdog on received packets.
- ``close()`` joins a receive thread that blocks in ``recv`` with a 1 s timeout, so closing takes
  about 1 s -> the link closes on a worker thread and several links close concurrently.

None of these needed a replacement driver class.
"""

from __future__ import annotations

import threading

import cflib.crtp

__all__ = ["ensure_drivers"]

_lock = threading.Lock()


def ensure_drivers() -> None:
    """Initialise cflib's drivers (radio, USB, UDP, ...) unless something already did."""
    with _lock:
        if not cflib.crtp.CLASSES:
            cflib.crtp.init_drivers()
