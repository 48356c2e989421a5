"""Simulated PX4 vehicles served where a mission's ``udpin://`` links listen: one shared UDP
socket per link port (``gcs sim --mission``).

A mission's MAVLink vehicles on ``udpin://HOST:PORT`` are reached by one link per URI, which
listens on PORT and tells the vehicles behind it apart by system id (up to 254 of them, as
several PX4s behind one radio). :func:`port_groups` groups the vehicles by that port;
:class:`SwarmSet` runs one :class:`~sim.mavlink.swarm.SimSwarm` per group, in shared-port mode
(one socket, frames of many vehicles packed into each datagram), or a single per-vehicle-port
swarm when every vehicle has a port of its own (PX4 SITL's 14540 + i layout). It offers what
``gcs sim`` uses of a swarm: start, close, endpoints, true positions, signing.
"""

from __future__ import annotations

from collections.abc import Sequence
from dataclasses import dataclass
from typing import Any
from urllib.parse import urlsplit

import numpy as np

from .signing import VehicleSigning
from .swarm import Endpoint, SimSwarm

__all__ = ["PortGroup", "SwarmSet", "port_groups", "retarget"]

_ANY = ("0.0.0.0", "", "::")


@dataclass(frozen=True)
class PortGroup:
    """The vehicles (rows of the mission's vehicle list) behind one ``udpin://`` link: where
    they send (``gcs_host``, ``gcs_port``)."""

    gcs_host: str
    gcs_port: int
    rows: tuple[int, ...]


def port_groups(uris: Sequence[str], default_host: str = "127.0.0.1") -> list[PortGroup] | None:
    """The vehicles of ``uris`` (one link URI per vehicle) grouped by ``udpin://`` host and
    port, in order of first appearance; None unless every URI is ``udpin://HOST:PORT`` with a
    port (then the old ``--gcs-port`` + i layout applies). A link that listens on every
    interface (``0.0.0.0``) is sent to on ``default_host``."""
    groups: dict[tuple[str, int], list[int]] = {}
    for row, uri in enumerate(uris):
        parts = urlsplit(uri)
        try:
            port = parts.port
        except ValueError:
            return None
        if parts.scheme.lower() != "udpin" or not port:
            return None
        host = parts.hostname or ""
        groups.setdefault((default_host if host in _ANY else host, port), []).append(row)
    return [PortGroup(h, p, tuple(rows)) for (h, p), rows in groups.items()]


def retarget(groups: Sequence[PortGroup], host: str, base_port: int) -> list[PortGroup]:
    """``groups`` sending to ``host``, group k to ``base_port + k`` instead of where their links
    listen: ``gcs sim --mission M --gcs-port P`` puts a proxy (``gcs impair``) or a router in
    between. With a port per vehicle, vehicle i sends to ``P + i``. ``base_port`` 0: every
    group waits to be contacted, as ``--gcs-port 0`` does without a mission."""
    return [PortGroup(host, base_port + k if base_port else 0, g.rows)
            for k, g in enumerate(groups)]


class SwarmSet:
    """Several :class:`SimSwarm` as one: a swarm per :class:`PortGroup` (shared port), or one
    per-vehicle-port swarm when every group has one vehicle.

    ``positions``: (N, 3) m world ENU start positions of every vehicle; ``system_ids`` one per
    vehicle; ``signing_keys`` one per vehicle (or None); ``ekf_origins`` (in ``options``) one
    row per vehicle; ``local_base_port``: group g binds ``local_base_port + g`` (0: any free
    port). Other ``options`` go to every swarm as they are.
    """

    def __init__(self, positions: np.ndarray, system_ids: Sequence[int],
                 groups: Sequence[PortGroup], *, local_host: str, local_base_port: int,
                 signing_keys: Sequence[Any] | None = None, **options: Any) -> None:
        positions = np.asarray(positions, dtype=float).reshape(-1, 3)
        keys = list(signing_keys) if signing_keys else [None] * len(positions)
        origins = options.pop("ekf_origins", None)
        self.rows: list[int] = []
        self.swarms: list[SimSwarm] = []

        def swarm(rows: Sequence[int], **where: Any) -> SimSwarm:
            idx = list(rows)
            extra = dict(options)
            if origins is not None:
                extra["ekf_origins"] = np.asarray(origins, dtype=float)[idx]
            self.rows.extend(idx)
            return SimSwarm(positions[idx], [system_ids[i] for i in idx], local_host=local_host,
                            signing_keys=[keys[i] for i in idx], **where, **extra)

        if all(len(g.rows) == 1 for g in groups) and len({g.gcs_host for g in groups}) == 1:
            self.swarms.append(swarm(
                [g.rows[0] for g in groups], gcs_host=groups[0].gcs_host,
                gcs_ports=[g.gcs_port for g in groups], local_base_port=local_base_port))
        else:
            for k, g in enumerate(groups):
                self.swarms.append(swarm(
                    g.rows, gcs_host=g.gcs_host, gcs_ports=[g.gcs_port], shared_port=True,
                    local_base_port=local_base_port + k if local_base_port else 0))

    async def start(self) -> None:
        try:
            for s in self.swarms:
                await s.start()
        except BaseException:
            await self.close()
            raise

    async def close(self) -> None:
        for s in self.swarms:
            await s.close()

    def _order(self) -> np.ndarray:
        """For each vehicle of the mission's order, its index in the swarms' concatenation."""
        order = np.empty(len(self.rows), dtype=int)
        order[np.array(self.rows, dtype=int)] = np.arange(len(self.rows))
        return order

    def true_positions(self) -> np.ndarray:
        """(N, 3) m world ENU, in the order of ``positions``."""
        return np.concatenate([s.true_positions() for s in self.swarms])[self._order()]

    def endpoints(self) -> list[Endpoint]:
        eps = [ep for s in self.swarms for ep in s.endpoints()]
        return [eps[k] for k in self._order()]

    @property
    def signing(self) -> list[VehicleSigning]:
        return [sg for s in self.swarms for sg in s.signing]
