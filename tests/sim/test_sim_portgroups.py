"""gcs sim --mission: vehicles grouped by the udpin:// port their link listens on."""

from __future__ import annotations

import argparse
import asyncio

import numpy as np

from sim.mavlink.cli import SimOptions, add_sim_arguments
from sim.mavlink.portgroups import PortGroup, SwarmSet, port_groups, retarget
from tests.support.net import free_udp_range


def test_vehicles_sharing_a_port_form_one_group_in_order() -> None:
    uris = ["udpin://127.0.0.1:14600", "udpin://0.0.0.0:14601", "udpin://127.0.0.1:14600"]
    assert port_groups(uris) == [PortGroup("127.0.0.1", 14600, (0, 2)),
                                 PortGroup("127.0.0.1", 14601, (1,))]


def test_a_given_gcs_port_puts_the_kth_link_port_at_it_plus_k() -> None:
    """gcs sim --mission M --gcs-port P (a gcs impair in between, docs/security.md): the
    vehicles of the k-th link port send to P + k, in the groups they had."""
    uris = ["udpin://127.0.0.1:14600", "udpin://127.0.0.1:14601", "udpin://127.0.0.1:14600"]
    assert retarget(port_groups(uris) or [], "127.0.0.2", 24540) == [
        PortGroup("127.0.0.2", 24540, (0, 2)), PortGroup("127.0.0.2", 24541, (1,))]
    assert [g.gcs_port for g in retarget(port_groups(uris) or [], "127.0.0.1", 0)] == [0, 0]


def test_the_gcs_port_is_left_to_the_mission_unless_given() -> None:
    parser = argparse.ArgumentParser()
    add_sim_arguments(parser)
    assert parser.parse_args([]).gcs_port is None
    assert SimOptions.from_namespace(parser.parse_args([])).gcs_port == 14540
    assert SimOptions.from_namespace(parser.parse_args(["--gcs-port", "24540"])).gcs_port == 24540


def test_any_other_link_keeps_the_old_layout() -> None:
    assert port_groups(["udpin://127.0.0.1:14600", "udpout://127.0.0.1:14580"]) is None
    assert port_groups(["udpin://127.0.0.1:0"]) is None


def test_a_swarm_set_reports_endpoints_and_positions_in_mission_order() -> None:
    a, b = free_udp_range(2)
    uris = [f"udpin://127.0.0.1:{p}" for p in (a, b, a)]
    starts = np.array([[0.0, 0.0, 0.0], [1.0, 0.0, 0.0], [2.0, 0.0, 0.0]])

    async def run() -> None:
        swarm = SwarmSet(starts, [1, 1, 2], port_groups(uris), local_host="127.0.0.1",
                         local_base_port=0)
        await swarm.start()
        try:
            eps = swarm.endpoints()
            assert [(e.system_id, e.uri) for e in eps] == list(zip([1, 1, 2], uris, strict=True))
            assert eps[0].local_port == eps[2].local_port != eps[1].local_port
            assert np.allclose(swarm.true_positions(), starts)
        finally:
            await swarm.close()

    asyncio.run(run())
