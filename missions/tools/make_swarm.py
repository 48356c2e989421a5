"""Write a sharded swarm mission: N vehicles in G groups, each group behind its own
``udpin://127.0.0.1:PORT`` link (system ids 1..N/G), as one radio or network segment per
``gcs link`` process would be.

    .venv/bin/python missions/tools/make_swarm.py > missions/swarm1000.yaml
    .venv/bin/python missions/tools/make_swarm.py --vehicles 8 --groups 2 --base-port 14600

The vehicles start on one grid (``--columns`` per row, ``--spacing`` m apart, group g on the
rows after group g-1's), fly a filled arrow to one goal and land. Standard library only.
"""

from __future__ import annotations

import argparse
import math
import sys
from collections.abc import Sequence

__all__ = ["main", "swarm_mission"]


def swarm_mission(n: int = 1000, groups: int = 4, base_port: int = 14600, *,
                  columns: int = 50, spacing: float = 1.0, control_hz: float = 10.0,
                  v_max: float = 1.0, name: str = "swarm1000", host: str = "127.0.0.1",
                  latency_s: float = 0.05, latency_jitter_s: float = 0.05) -> str:
    """The mission file's text (YAML). ``n`` must divide into ``groups`` of at most 254."""
    if n % groups or n // groups > 254:
        raise ValueError(f"{n} vehicles do not split into {groups} groups of at most 254")
    per = n // groups
    rows = math.ceil(n / columns)
    origin = (4.0, 4.0)
    # The filled arrow of n vehicles 1.2 m apart is about 0.59 sqrt(n) x 1.16 sqrt(n) m (73 x
    # 37 m at 1000); the room holds it at the goal with its walls' margin to spare.
    side = 1.2 * math.sqrt(n)
    size_x = max(12.0, origin[0] + columns * spacing + 0.8 * side)
    size_y = max(12.0, origin[1] + rows * spacing + 2.6 * side)
    goal = (round(size_x / 2, 1), round(size_y - 1.4 * side, 1), 1.5)
    lines = [
        f"# {n} simulated PX4-like vehicles in {groups} shards of {per}, each shard behind one",
        f"# udpin:// link port ({base_port}..{base_port + groups - 1}, system ids 1..{per}):",
        "# one `gcs sim` and one `gcs link` process per shard, one planner, one router",
        "# (docs/scaleout.md). Written by missions/tools/make_swarm.py; regenerate rather",
        "# than edit. Shard k (k = 0..): --vehicles "
        f"uav{{{per}k+1}}..uav{{{per}(k+1)}}, e.g. uav1..uav{per}.",
        f"name: {name}",
        "vehicles:",
    ]
    for k in range(n):
        r, c = divmod(k, columns)
        port = base_port + k // per
        x, y = origin[0] + c * spacing, origin[1] + r * spacing
        lines.append(f"  - {{id: uav{k + 1}, link: \"udpin://{host}:{port}\", "
                     f"system_id: {k % per + 1}, start: [{x:.1f}, {y:.1f}, 0.0]}}")
    lines += [
        "formation: {shape: filled_arrow, spacing: 1.2, altitude: 1.5}",
        f"gains: {{v_max: {float(v_max)!r}, delta: 0.004, safety_priority: true}}",
        # Each link process places its vehicles from the origin they report, relative to the
        # datum (a shard without the mission's anchor vehicle needs it): PX4 SITL's home.
        f"arena: {{size: [{size_x:.1f}, {size_y:.1f}, 6.0], wall_influence: 0.6,",
        "        datum: {lat: 47.397742, lon: 8.545594, alt: 488.0}}",
        "goals:",
        f"  points: [[{goal[0]}, {goal[1]}, {goal[2]}]]",
        "  tolerance: 0.5",
        "  timeout_s: 600",
        f"control: {{rate_hz: {control_hz:g}}}",
        # rejoin: a shard whose telemetry stalls for the loss time on a loaded machine (its
        # vehicles hover on the link's expiring set points meanwhile) flies on once heard
        # again, instead of 250 vehicles told to land.
        "timeouts: {connect_s: 120, vehicle_lost_s: 2.0, takeoff_s: 120, land_s: 120,",
        "          rejoin: true}",
        # Set points go planner -> router -> gcs link -> UDP -> vehicle: the filter allows for
        # that path's delay and its spread (docs/safety.md).
        f"safety: {{latency_s: {latency_s:g}, latency_jitter_s: {latency_jitter_s:g}}}",
        # Through a router on a loaded machine a whole shard's telemetry can arrive 0.6-0.8 s
        # after its stamp for seconds on end (take-off, with a thousand vehicles' commands in
        # flight): with the default 0.5 s every such sample was refused as stale and the
        # shard's tracks ended. The safety filter allows for each sample's real age.
        "estimator: {max_age_s: 1.0}",
    ]
    return "\n".join(lines) + "\n"


def main(argv: Sequence[str] | None = None) -> int:
    p = argparse.ArgumentParser(prog="make_swarm", description=__doc__.split("\n\n")[0])
    p.add_argument("--vehicles", type=int, default=1000, help="vehicle count (default 1000)")
    p.add_argument("--groups", type=int, default=4,
                   help="shards, one udpin:// port each (default 4)")
    p.add_argument("--base-port", type=int, default=14600,
                   help="UDP port of shard 0's link; shard k: +k (default 14600)")
    p.add_argument("--columns", type=int, default=50, help="vehicles per row of the start grid")
    p.add_argument("--spacing", type=float, default=1.0, help="start grid spacing, m")
    p.add_argument("--control-hz", type=float, default=10.0, help="control rate, Hz")
    p.add_argument("--v-max", type=float, default=1.0, help="speed limit, m/s (default 1)")
    p.add_argument("--name", default="swarm1000", help="mission name (bus prefix swarm/NAME)")
    a = p.parse_args(argv)
    try:
        sys.stdout.write(swarm_mission(a.vehicles, a.groups, a.base_port, columns=a.columns,
                                       spacing=a.spacing, control_hz=a.control_hz, v_max=a.v_max,
                                       name=a.name))
    except ValueError as exc:
        print(f"make_swarm: {exc}", file=sys.stderr)
        return 2
    return 0


if __name__ == "__main__":
    sys.exit(main())
