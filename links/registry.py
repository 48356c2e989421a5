"""Links chosen by URI scheme, from a registry rather than a chain of ifs.

Each protocol package registers a factory for its schemes; :func:`open_link` finds it. The
registry is an ordinary object (no module-level state): the service builds one with
:func:`default_registry` and tests can build their own.
"""

from __future__ import annotations

from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from links.base import Link

__all__ = ["LinkRegistry", "LinkTarget", "UnknownScheme", "default_registry", "scheme_of"]


@dataclass(frozen=True)
class LinkTarget:
    """One vehicle to reach through a link: the mission's id and, where the protocol has one,
    its address on the link (MAVLink system id; Crazyflie radio address is in the URI)."""

    vehicle_id: str
    system_id: int | None = None


LinkFactory = Callable[..., Link]  # (uri, targets, **options) -> Link


class UnknownScheme(ValueError):
    pass


def scheme_of(uri: str) -> str:
    return urlsplit(uri).scheme.lower()


@dataclass
class LinkRegistry:
    factories: dict[str, LinkFactory] = field(default_factory=dict)

    def register(self, schemes: Sequence[str], factory: LinkFactory) -> None:
        for s in schemes:
            self.factories[s.lower()] = factory

    def open(self, uri: str, targets: Sequence[LinkTarget], **options: object) -> Link:
        scheme = scheme_of(uri)
        try:
            factory = self.factories[scheme]
        except KeyError:
            known = ", ".join(sorted(f"{k}://" for k in self.factories)) or "none"
            raise UnknownScheme(
                f"no link for URI scheme {scheme!r} in {uri!r} (known: {known})"
            ) from None
        return factory(uri, list(targets), **options)


def default_registry() -> LinkRegistry:
    """Every link this distribution ships, by scheme (imported here, not at module import, so
    that building a registry is what loads the protocol stacks)."""
    from links.crazyflie import register as register_crazyflie
    from links.mavlink import register as register_mavlink

    reg = LinkRegistry()
    register_mavlink(reg)
    register_crazyflie(reg)
    return reg
