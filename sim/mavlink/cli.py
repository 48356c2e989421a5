"""``gcs sim``: run simulated PX4-like multicopters (UDP) or ArduCopters (TCP) until Ctrl-C.

The ``gcs`` CLI builds its ``sim`` subcommand from :func:`add_sim_arguments` (the options, on a
subparser) and :func:`run_sim` (run on the parsed options); :func:`main` is the same thing
standalone (``python -m sim.mavlink --vehicles 5``, ``--autopilot ardupilot``).
"""

from __future__ import annotations

import argparse
import asyncio
import contextlib
import gc
import math
import signal
import sys
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any, TextIO

import numpy as np

from links.mavlink.signing import load_key_file
from sim.trace import TruthTrace

from .coordinates import GeoOrigin
from .portgroups import PortGroup, SwarmSet
from .swarm import SimSwarm
from .tcpswarm import SITL_BASE_PORT, ArduPilotSwarm

__all__ = ["SimOptions", "add_sim_arguments", "grid_positions", "main", "run_sim"]


@dataclass(frozen=True)
class SimOptions:
    """Parsed ``gcs sim`` options. Positions are (N, 3) m world ENU, or None for a grid."""

    vehicles: int = 1
    positions: tuple[tuple[float, float, float], ...] | None = None
    spacing: float = 1.0
    first_system_id: int = 1
    gcs_host: str = "127.0.0.1"
    gcs_port: int = 14540
    local_host: str = "127.0.0.1"
    local_port: int = 14580
    shared_port: bool = False
    telemetry_hz: float = 50.0
    physics_hz: float = 200.0  # the vehicle model's integration rate (PX4: ticks at this rate)
    params: tuple[tuple[str, float], ...] = ()
    trace: str | None = None  # CSV of the true positions (sim/trace.py)
    # Key files: none (no signing until SETUP_SIGNING), one for every vehicle, or one each.
    signing_keys: tuple[str | None, ...] = ()
    autopilot: str = "px4"  # or "ardupilot" (TCP serial ports, as SITL)
    tcp_port: int = SITL_BASE_PORT  # ArduPilot: vehicle i listens on tcp_port + 10 i (0: any)
    boot_s: float | None = None  # boot to position/arming; None: 1 s (PX4), 5 s (ArduPilot)
    origin_noise_m: float = 0.0  # Gaussian noise of each EKF origin per axis, m (seeded)
    datum: tuple[float, float, float] | None = None  # lat, lon (deg), alt (m) of world (0,0,0)
    # World ENU of each vehicle's local origin (a mission's vehicles[k].origin); None: starts.
    origins: tuple[tuple[float, float, float], ...] | None = None
    tcp_ports: tuple[int, ...] | None = None  # ArduPilot: each vehicle's port (a mission's)
    # Each vehicle's system id (a mission's); None: first_system_id + i.
    system_ids: tuple[int, ...] | None = None
    # PX4: the vehicles behind each udpin:// link port of a mission (one socket per group);
    # None: the gcs_port + i layout.
    port_groups: tuple[PortGroup, ...] | None = None

    @classmethod
    def from_namespace(cls, ns: argparse.Namespace) -> SimOptions:
        positions = tuple(tuple(p) for p in ns.position) if ns.position else None
        if not isinstance(ns.vehicles, int):  # a slice (uav1..uav250) names a mission's ids
            raise ValueError(f"--vehicles {ns.vehicles}: a slice of ids needs --mission "
                             "(without it, --vehicles is a count 1..250)")
        vehicles = len(positions) if positions else ns.vehicles
        return cls(
            vehicles=vehicles, positions=positions, spacing=ns.spacing,
            first_system_id=ns.first_system_id, gcs_host=ns.gcs_host,
            gcs_port=14540 if ns.gcs_port is None else ns.gcs_port,
            local_host=ns.bind, local_port=ns.local_port, shared_port=ns.shared_port,
            telemetry_hz=ns.telemetry_hz, params=tuple(ns.param or ()),
            physics_hz=getattr(ns, "physics_hz", 200.0),
            trace=getattr(ns, "trace", None),
            signing_keys=(ns.signing_key,) if getattr(ns, "signing_key", None) else (),
            autopilot=getattr(ns, "autopilot", None) or "px4",
            tcp_port=getattr(ns, "tcp_port", SITL_BASE_PORT),
            boot_s=getattr(ns, "boot_s", None),
            origin_noise_m=getattr(ns, "origin_noise", 0.0) or 0.0,
            datum=getattr(ns, "datum", None),
        )

    def start_positions(self) -> np.ndarray:
        if self.positions is not None:
            return np.array(self.positions, dtype=float).reshape(-1, 3)
        return grid_positions(self.vehicles, self.spacing)


def grid_positions(n: int, spacing: float) -> np.ndarray:
    """``n`` start positions on the floor, a square-ish grid ``spacing`` m apart, from (0, 0)."""
    cols = max(1, math.ceil(math.sqrt(n)))
    k = np.arange(n)
    return np.stack([(k % cols) * spacing, (k // cols) * spacing, np.zeros(n)], axis=1)


def _position(text: str) -> tuple[float, float, float]:
    try:
        x, y, z = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected x,y,z in metres (ENU), got {text!r}") from None
    return (x, y, z)


def _datum(text: str) -> tuple[float, float, float]:
    try:
        lat, lon, alt = (float(v) for v in text.split(","))
    except ValueError:
        raise argparse.ArgumentTypeError(
            f"expected LAT,LON,ALT (deg, deg, m), got {text!r}"
        ) from None
    if not (abs(lat) <= 90 and abs(lon) <= 180 and math.isfinite(alt)):
        raise argparse.ArgumentTypeError(f"latitude/longitude out of range in {text!r}")
    return (lat, lon, alt)


def _param(text: str) -> tuple[str, float]:
    name, sep, value = text.partition("=")
    try:
        if not sep:
            raise ValueError
        return (name.strip().upper(), float(value))
    except ValueError:
        raise argparse.ArgumentTypeError(f"expected NAME=VALUE, got {text!r}") from None


def _count_or_slice(text: str) -> int | str:
    """``--vehicles``: a count 1..250, or (with ``--mission``) a slice of the mission's ids."""
    return _positive_int(text) if text.strip().isdigit() else text


def _physics_hz(text: str) -> float:
    try:
        value = float(text)
    except ValueError:
        value = float("nan")
    if not 20.0 <= value <= 1000.0:
        raise argparse.ArgumentTypeError(f"expected 20..1000 Hz, got {text!r}")
    return value


def _positive_int(text: str) -> int:
    value = int(text)
    if not 1 <= value <= 250:
        raise argparse.ArgumentTypeError(f"expected 1..250, got {value}")
    return value


def add_sim_arguments(parser: argparse.ArgumentParser) -> argparse.ArgumentParser:
    """Add the ``gcs sim`` options to ``parser`` (a subparser or a fresh one)."""
    parser.add_argument("--vehicles", "-n", type=_count_or_slice, default=1, metavar="N|SLICE",
                        help="number of vehicles, 1..250 (ignored when --position is given); "
                             "with --mission, a shard of its vehicles instead: ids and ranges, "
                             "e.g. uav1..uav250 or uav1..uav10,uav20")
    parser.add_argument("--position", action="append", type=_position, metavar="X,Y,Z",
                        help="start position of one vehicle, m world ENU (repeat per vehicle)")
    parser.add_argument("--spacing", type=float, default=1.0,
                        help="grid spacing of default start positions, m")
    parser.add_argument("--first-system-id", type=_positive_int, default=1,
                        help="MAVLink system id of vehicle 0 (vehicle i: +i; default 1)")
    parser.add_argument("--gcs-host", default="127.0.0.1", help="where telemetry goes first")
    parser.add_argument("--gcs-port", type=int, default=None,
                        help="GCS UDP port of vehicle 0 (vehicle i: +i; 0: wait to be contacted; "
                             "default 14540, or with --mission where each vehicle's udpin:// "
                             "link listens; given with --mission, the k-th link port's vehicles "
                             "send to it + k, e.g. through gcs impair)")
    parser.add_argument("--bind", default="127.0.0.1", help="local address to listen on")
    parser.add_argument("--local-port", type=int, default=14580,
                        help="local UDP port of vehicle 0 (vehicle i: +i; 0: OS-assigned)")
    parser.add_argument("--shared-port", action="store_true",
                        help="all vehicles on one local port and one GCS port")
    parser.add_argument("--telemetry-hz", type=float, default=50.0,
                        help="LOCAL_POSITION_NED and ATTITUDE rate, Hz")
    parser.add_argument("--physics-hz", type=_physics_hz, default=200.0, metavar="HZ",
                        help="rate of the vehicle model's integration steps, Hz (PX4-like "
                             "vehicles; default 200; 50 saves about 15 %% of a large swarm's "
                             "CPU)")
    parser.add_argument("--trace", metavar="FILE.csv",
                        help="write the vehicles' true positions (ENU, m) at 50 Hz to FILE")
    parser.add_argument("--signing-key", metavar="FILE",
                        help="MAVLink 2 signing key file of every vehicle (gcs keys create): "
                             "they sign what they send and refuse what is not signed with it")
    parser.add_argument("--autopilot", choices=("px4", "ardupilot"), default=None,
                        help="what the vehicles behave like: px4 (UDP, default) or ardupilot "
                             "(ArduCopter on TCP serial ports, as SITL)")
    parser.add_argument("--tcp-port", type=int, default=SITL_BASE_PORT,
                        help="ardupilot: TCP port of vehicle 0 (vehicle i: +10 i; 0: OS-chosen)")
    parser.add_argument("--boot-s", type=float, default=None, metavar="S",
                        help="boot to position estimate and arming, s (default: px4 1, "
                             "ardupilot 5; real ArduPilot SITL takes ~40)")
    parser.add_argument("--origin-noise", type=float, default=0.0, metavar="M",
                        help="noise of each vehicle's EKF origin, m per axis (seeded; default 0)")
    parser.add_argument("--datum", type=_datum, metavar="LAT,LON,ALT",
                        help="geodetic position of world (0,0,0) (default: PX4 SITL's home)")
    parser.add_argument("--param", action="append", type=_param, metavar="NAME=VALUE",
                        help="PX4 parameter for every vehicle, e.g. COM_OF_LOSS_T=1.0")
    return parser


def system_ids(opts: SimOptions) -> list[int]:
    """Each vehicle's MAVLink system id."""
    if opts.system_ids is not None:
        return list(opts.system_ids)
    return [opts.first_system_id + k for k in range(opts.start_positions().shape[0])]


def _build_swarm(opts: SimOptions) -> SimSwarm | ArduPilotSwarm | SwarmSet:
    positions = opts.start_positions()
    ids = system_ids(opts)
    frame: dict[str, Any] = {"origin_noise_m": opts.origin_noise_m}
    if opts.datum is not None:
        frame["origin"] = GeoOrigin(*opts.datum)
    if opts.origins is not None:
        frame["ekf_origins"] = np.array(opts.origins, dtype=float)
    if opts.boot_s is not None:
        frame["position_ready_s"] = opts.boot_s
    if opts.autopilot == "ardupilot":
        if any(opts.signing_keys):
            raise ValueError("MAVLink signing is not simulated for ArduPilot vehicles")
        return ArduPilotSwarm(positions, ids, host=opts.local_host, base_port=opts.tcp_port,
                              ports=opts.tcp_ports, params=dict(opts.params), **frame)
    # KeyFileError is a ValueError: one line, as for any bad option.
    keys = [load_key_file(k) if k else None for k in opts.signing_keys] or None
    if keys is not None and len(keys) == 1:
        keys = keys * len(ids)
    if opts.port_groups is not None:
        return SwarmSet(positions, ids, opts.port_groups, local_host=opts.local_host,
                        local_base_port=opts.local_port, telemetry_hz=opts.telemetry_hz,
                        physics_hz=opts.physics_hz,
                        params=dict(opts.params), signing_keys=keys, **frame)
    return SimSwarm(
        positions, ids, gcs_host=opts.gcs_host, gcs_base_port=opts.gcs_port,
        local_host=opts.local_host, local_base_port=opts.local_port,
        shared_port=opts.shared_port, telemetry_hz=opts.telemetry_hz, params=dict(opts.params),
        physics_hz=opts.physics_hz,
        signing_keys=keys, **frame,
    )


async def run_sim(
    args: argparse.Namespace | SimOptions,
    *,
    stop: asyncio.Event | None = None,
    out: TextIO | None = None,
    freeze_gc: bool = True,
) -> int:
    """Run the swarm, print its endpoints, stop on SIGINT/SIGTERM (or ``stop``). Returns 0.

    ``freeze_gc`` calls ``gc.freeze()`` once started: right for a process that is the simulator,
    wrong for one that hosts other work (tests pass False).
    """
    opts = args if isinstance(args, SimOptions) else SimOptions.from_namespace(args)
    out = out or sys.stdout
    stop = stop or asyncio.Event()
    loop = asyncio.get_running_loop()
    installed = []
    for sig in (signal.SIGINT, signal.SIGTERM):
        with contextlib.suppress(NotImplementedError, RuntimeError, ValueError):
            loop.add_signal_handler(sig, stop.set)
            installed.append(sig)
    swarm = _build_swarm(opts)
    trace = None
    try:
        await swarm.start()
        if opts.trace:
            ids = system_ids(opts)
            trace = TruthTrace(Path(opts.trace), ids, swarm.true_positions)
            trace.start()
        # This process is the simulator's: move what exists now (numpy, scipy, pymavlink) out of
        # the collector's reach, so full collections stop pausing the real-time loop (~40 ms).
        if freeze_gc:
            gc.freeze()
        positions = swarm.true_positions()
        kind = "ArduCopter" if isinstance(swarm, ArduPilotSwarm) else "PX4 multicopter"
        print(f"{len(positions)} simulated {kind}(s); Ctrl-C stops.", file=out)
        print("sysid  local port  start ENU (m)          GCS link URI", file=out)
        for ep, p in zip(swarm.endpoints(), positions, strict=True):
            where = f"{p[0]:6.2f} {p[1]:6.2f} {p[2]:5.2f}"
            print(f"{ep.system_id:5d}  {ep.local_port:10d}  {where:21s}  {ep.uri}", file=out)
        signing = swarm.signing if isinstance(swarm, SimSwarm | SwarmSet) else []
        prints = sorted({sg.key.fingerprint for sg in signing if sg.key is not None})
        if prints:
            print(f"MAVLink signing on: key {', '.join(prints)}", file=out)
        out.flush()
        await stop.wait()
    finally:
        if trace is not None:
            await trace.close()
        await swarm.close()
        for sig in installed:
            loop.remove_signal_handler(sig)
    print("simulation stopped", file=out)
    return 0


def main(argv: Sequence[str] | None = None) -> int:
    """Standalone entry point: parse ``argv`` and run until Ctrl-C."""
    parser = add_sim_arguments(
        argparse.ArgumentParser(prog="gcs sim",
                                description="Simulated PX4-like multicopters or ArduCopters")
    )
    ns = parser.parse_args(argv)
    try:
        return asyncio.run(run_sim(ns))
    except OSError as exc:
        print(f"gcs sim: cannot open the vehicles' ports: {exc}", file=sys.stderr)
        return 1
    except (KeyError, ValueError) as exc:
        print(f"gcs sim: {exc}", file=sys.stderr)
        return 2
    except KeyboardInterrupt:
        return 0
