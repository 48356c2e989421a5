"""``gcs keys``: MAVLink 2 signing keys: create one, show its fingerprint, install it on a vehicle.

- ``gcs keys create FILE [--force]``: 32 random bytes (the OS's cryptographic source) as 64 hex
  digits, mode 0600; an existing file is kept unless ``--force``.
- ``gcs keys show FILE``: the key's fingerprint (never the key), after the checks every user
  of a key file makes (owner-only permissions, a real key).
- ``gcs keys install --key FILE --uri URI --system-id N [--current-key OLD]``: SETUP_SIGNING to
  the vehicle, proven by its next heartbeat signed with the new key
  (:func:`links.mavlink.provision.install_key`). SETUP_SIGNING carries the key in clear: do this
  over a channel you trust (a USB cable, wired Ethernet, loopback to a simulator).

A mission names the key on its link URIs: ``link: "udpin://0.0.0.0:14540?signing=keys/swarm.key"``
(relative to the mission file). Every mistake ends in one line (:class:`UserError`).
"""

from __future__ import annotations

import argparse
import asyncio
import sys

from gcs.cli.common import ExitCode, UserError
from links.mavlink.options import parse_endpoint
from links.mavlink.provision import ProvisionError, install_key
from links.mavlink.signing import KeyFileError, SigningKey, load_key_file, write_key_file

__all__ = ["add_arguments", "run"]

LOOPBACK = ("127.", "localhost", "::1")


def _system_id(text: str) -> int:
    try:
        value = int(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected an integer 1..255, got {text!r}") from None
    if not 1 <= value <= 255:
        raise argparse.ArgumentTypeError(f"expected 1..255, got {value}")
    return value


def _seconds(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected seconds, got {text!r}") from None
    if not 0 < value <= 600:
        raise argparse.ArgumentTypeError(f"expected 0 < seconds <= 600, got {value:g}")
    return value


def add_arguments(p: argparse.ArgumentParser) -> None:
    """The ``gcs keys`` subcommands, on its parser."""
    sub = p.add_subparsers(dest="keys_command", required=True, metavar="ACTION")
    c = sub.add_parser("create", help="a new random key in FILE (mode 0600)")
    c.add_argument("file", metavar="FILE", help="where to write the new key")
    c.add_argument("--force", action="store_true", help="replace FILE if it exists")
    s = sub.add_parser("show", help="the key's fingerprint (never the key)")
    s.add_argument("file", metavar="FILE", help="a key file (gcs keys create)")
    i = sub.add_parser(
        "install",
        help="send the key to a vehicle (SETUP_SIGNING) over a "
        "channel you trust, and check that it signs with it",
    )
    i.add_argument("--key", required=True, metavar="FILE", help="the key to install")
    i.add_argument(
        "--uri",
        required=True,
        help="how to reach the vehicle, e.g. udpin://127.0.0.1:14540 or "
        "serial:///dev/ttyACM0?baud=115200",
    )
    i.add_argument("--system-id", required=True, type=_system_id, metavar="N",
                   help="the vehicle's MAVLink system id, 1..255")
    i.add_argument(
        "--current-key",
        metavar="FILE",
        help="the key the vehicle signs with now, if any (a vehicle that signs "
        "takes a new key only signed with its current one)",
    )
    i.add_argument(
        "--timeout",
        type=_seconds,
        default=5.0,
        metavar="S",
        help="give up after S seconds (default 5)",
    )


def run(args: argparse.Namespace) -> int:
    """Run one ``gcs keys`` action; :attr:`ExitCode.OK` when it was done."""
    try:
        if args.keys_command == "create":
            path = write_key_file(args.file, SigningKey.generate(), force=args.force)
            key = load_key_file(path)
            print(
                f"{path}: new signing key {key.fingerprint} (mode 0600; keep it out of mission "
                "files and version control)"
            )
        elif args.keys_command == "show":
            key = load_key_file(args.file)
            print(f"{key.source}: signing key {key.fingerprint}")
        else:
            return _install(args)
    except KeyFileError as exc:
        raise UserError(str(exc)) from None
    return ExitCode.OK


def _install(args: argparse.Namespace) -> int:
    key = load_key_file(args.key)
    try:
        endpoint = parse_endpoint(args.uri)
    except ValueError as exc:
        raise UserError(f"--uri: {exc}") from None
    current = load_key_file(args.current_key) if args.current_key else None
    if endpoint.signing:  # the URI as a mission writes it: its key is the vehicle's current one
        in_uri = load_key_file(endpoint.signing)
        if current is not None and current != in_uri:
            raise UserError("--current-key and the URI's ?signing= name different keys")
        current = in_uri
    if current is not None and current == key:
        raise UserError(f"the vehicle's current key is already {key.fingerprint}")
    if endpoint.scheme != "serial" and not endpoint.host.startswith(LOOPBACK):
        print(
            "gcs keys: SETUP_SIGNING carries the key in clear; send it only over a link you trust",
            file=sys.stderr,
        )
    try:
        report = asyncio.run(
            install_key(args.uri, args.system_id, key, current=current, timeout_s=args.timeout)
        )
    except ProvisionError as exc:
        raise UserError(str(exc)) from None
    except (OSError, ValueError) as exc:
        raise UserError(f"cannot reach the vehicle on {args.uri}: {exc}") from None
    print(
        f"system {report.system_id}: signs with key {report.fingerprint} now (heard at "
        f"{report.address}; {report.attempts} SETUP_SIGNING sent)"
    )
    return ExitCode.OK
