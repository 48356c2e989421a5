"""Links chosen by URI scheme, from a registry rather than a chain of ifs.

Every link this distribution ships is listed here, statically: URI scheme -> the module and the
name of its factory ``(uri, targets, **options) -> Link``. The factory's module is imported the
first time a link of that scheme is opened, not when a registry is built nor when this module is
imported: checking a mission's schemes (:func:`known_schemes`) or building the service's registry
must not load pymavlink and cflib (nor fail where one of them is not installed).

The registry is an ordinary object (no module-level state): the service builds one with
:func:`default_registry`; tests build their own and :meth:`LinkRegistry.register` factories of
their choosing.
"""

from __future__ import annotations

import importlib
from collections.abc import Callable, Sequence
from dataclasses import dataclass, field
from urllib.parse import urlsplit

from links.base import Link, LinkTarget

__all__ = [
    "LazyFactory",
    "LinkFactory",
    "LinkRegistry",
    "LinkTarget",
    "UnknownScheme",
    "default_registry",
    "known_schemes",
    "protocol_of",
    "scheme_of",
    "schemes_of",
]

LinkFactory = Callable[..., Link]  # (uri, targets, **options) -> Link

# scheme -> (protocol package, name of its factory in that package). The one list of link schemes.
_SHIPPED: dict[str, tuple[str, str]] = {
    "udpin": ("links.mavlink", "open_mavlink_link"),
    "udpout": ("links.mavlink", "open_mavlink_link"),
    "tcp": ("links.mavlink", "open_mavlink_link"),
    "serial": ("links.mavlink", "open_mavlink_link"),
    "radio": ("links.crazyflie", "open_crazyflie"),
    "udp": ("links.crazyflie", "open_crazyflie"),
}


class UnknownScheme(ValueError):
    pass


def scheme_of(uri: str) -> str:
    """The URI's scheme, lower case (``"udpin"`` for ``udpin://0.0.0.0:14540``)."""
    return urlsplit(uri).scheme.lower()


def known_schemes() -> tuple[str, ...]:
    """Every URI scheme a shipped link serves: udpin, udpout, tcp, serial (MAVLink), radio, udp
    (Crazyflie)."""
    return tuple(_SHIPPED)


def schemes_of(package: str) -> tuple[str, ...]:
    """The schemes served by one protocol package (``"links.mavlink"``, ``"links.crazyflie"``)."""
    return tuple(s for s, (pkg, _) in _SHIPPED.items() if pkg == package)


def protocol_of(uri_or_scheme: str) -> str | None:
    """The protocol package that serves a URI or bare scheme, or None for an unknown scheme."""
    scheme = scheme_of(uri_or_scheme) if "://" in uri_or_scheme else uri_or_scheme.lower()
    entry = _SHIPPED.get(scheme)
    return entry[0] if entry is not None else None


@dataclass(frozen=True)
class LazyFactory:
    """A factory named by module and attribute, imported on its first call."""

    module: str
    name: str

    def __call__(self, uri: str, targets: Sequence[LinkTarget], **options: object) -> Link:
        factory = getattr(importlib.import_module(self.module), self.name)
        return factory(uri, targets, **options)


@dataclass
class LinkRegistry:
    factories: dict[str, LinkFactory] = field(default_factory=dict)

    def register(self, schemes: Sequence[str], factory: LinkFactory) -> None:
        for s in schemes:
            self.factories[s.lower()] = factory

    def open(self, uri: str, targets: Sequence[LinkTarget], **options: object) -> Link:
        """A new (not started) link to ``targets`` at ``uri``; :class:`UnknownScheme` if no
        factory serves the URI's scheme, ValueError from the factory for bad options."""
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
    """Every link this distribution ships, by scheme (one factory object per package; nothing
    is imported until a link is opened)."""
    reg = LinkRegistry()
    lazy: dict[tuple[str, str], LazyFactory] = {}
    for scheme, entry in _SHIPPED.items():
        factory = lazy.setdefault(entry, LazyFactory(*entry))
        reg.register((scheme,), factory)
    return reg
