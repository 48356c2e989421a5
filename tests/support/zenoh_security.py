"""The shipped zenoh security examples (docs/examples/zenoh/) on loopback, for tests.

:func:`open_acl_router` runs an example access-control router in this process (a zenoh session in
router mode) with only its listen endpoint and file paths overridden; :func:`open_acl_client`
opens a component's example client file against it. Two flavours: ``"usrpwd"`` (user and
password) and ``"mtls"`` (mutual TLS, identity from the certificate's common name; needs the
``openssl`` command, see :func:`make_pki`).
"""

from __future__ import annotations

import json
import subprocess
from collections.abc import Iterable
from dataclasses import dataclass
from pathlib import Path

import zenoh

from gcs.bus.session import SessionOptions, listen_locators, open_session
from tests.support.bus import ADMIN

__all__ = ["EXAMPLES", "IDENTITIES", "AclRouter", "make_pki", "open_acl_client", "open_acl_router"]

EXAMPLES = Path(__file__).resolve().parents[2] / "docs" / "examples" / "zenoh"
# Every identity the example policies know (a client file for each, both flavours).
IDENTITIES = ("planner", "link-1", "link-2", "operator", "observer")
_TLS = "transport/link/tls/"


def _j(value: object) -> str:
    return json.dumps(value)


def make_pki(d: Path, names: Iterable[str] = ("router", *IDENTITIES)) -> None:
    """A throw-away CA (``ca.pem``) and one EC certificate per name (``NAME.pem``/``NAME.key``,
    CN = name, valid for localhost and 127.0.0.1) in ``d``, with openssl."""

    def ssl(*args: str) -> None:
        subprocess.run(["openssl", *args], cwd=d, check=True, capture_output=True, timeout=60)

    ec = ["-newkey", "ec", "-pkeyopt", "ec_paramgen_curve:prime256v1", "-nodes"]
    ssl(
        "req",
        "-x509",
        *ec,
        "-keyout",
        "ca.key",
        "-out",
        "ca.pem",
        "-days",
        "2",
        "-subj",
        "/CN=swarm-test-ca",
    )
    for name in names:
        ssl("req", *ec, "-keyout", f"{name}.key", "-out", f"{name}.csr", "-subj", f"/CN={name}")
        (d / f"{name}.ext").write_text(
            "subjectAltName=DNS:localhost,IP:127.0.0.1\nbasicConstraints=CA:FALSE\n"
            "keyUsage=digitalSignature\nextendedKeyUsage=serverAuth,clientAuth\n"
        )
        ssl(
            "x509",
            "-req",
            "-in",
            f"{name}.csr",
            "-CA",
            "ca.pem",
            "-CAkey",
            "ca.key",
            "-CAcreateserial",
            "-out",
            f"{name}.pem",
            "-days",
            "2",
            "-extfile",
            f"{name}.ext",
        )


@dataclass
class AclRouter:
    """A running example router: ``endpoint`` is what its clients connect to."""

    flavour: str
    session: zenoh.Session
    endpoint: str
    pki: Path | None

    def close(self) -> None:
        self.session.close()


def open_acl_router(flavour: str, pki: Path | None = None) -> AclRouter:
    """The example router of ``flavour`` on an OS-chosen loopback port (``pki``: the folder of
    :func:`make_pki`, for ``"mtls"``)."""
    if flavour == "usrpwd":
        s = open_session(
            SessionOptions(
                config_file=EXAMPLES / "router-usrpwd-acl.json5",
                overrides=(
                    *ADMIN,
                    ("listen/endpoints", _j(["tcp/127.0.0.1:0"])),
                    (
                        "transport/auth/usrpwd/dictionary_file",
                        _j(str(EXAMPLES / "credentials.txt")),
                    ),
                ),
            )
        )
        return AclRouter(flavour, s, listen_locators(s)[0], None)
    if flavour != "mtls" or pki is None:
        raise ValueError(f"unknown flavour {flavour!r} (mtls needs a pki folder)")
    s = open_session(
        SessionOptions(
            config_file=EXAMPLES / "router-mtls-acl.json5",
            overrides=(
                *ADMIN,
                ("listen/endpoints", _j(["tls/127.0.0.1:0"])),
                (_TLS + "root_ca_certificate", _j(str(pki / "ca.pem"))),
                (_TLS + "listen_certificate", _j(str(pki / "router.pem"))),
                (_TLS + "listen_private_key", _j(str(pki / "router.key"))),
            ),
        )
    )
    port = listen_locators(s)[0].rsplit(":", 1)[1]
    # The name the router's certificate carries.
    return AclRouter(flavour, s, f"tls/localhost:{port}", pki)


def open_acl_client(router: AclRouter, who: str, password: str | None = None) -> zenoh.Session:
    """``who``'s example client file, connected to ``router`` (``password`` overrides the
    file's, user/password flavour only)."""
    over = [("connect/endpoints", _j([router.endpoint]))]
    if router.flavour == "usrpwd":
        if password is not None:
            over.append(("transport/auth/usrpwd/password", _j(password)))
        return open_session(
            SessionOptions(
                config_file=EXAMPLES / f"client-usrpwd-{who}.json5", overrides=tuple(over)
            )
        )
    pki = router.pki
    assert pki is not None
    over += [
        (_TLS + "root_ca_certificate", _j(str(pki / "ca.pem"))),
        (_TLS + "connect_certificate", _j(str(pki / f"{who}.pem"))),
        (_TLS + "connect_private_key", _j(str(pki / f"{who}.key"))),
    ]
    return open_session(
        SessionOptions(config_file=EXAMPLES / f"client-mtls-{who}.json5", overrides=tuple(over))
    )
