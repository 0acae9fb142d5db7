"""The local cluster of a fleet listens on this machine only: scheduler, workers and the
dashboard bind to the loopback interface, never to all interfaces."""

from __future__ import annotations

import ipaddress

import psutil

from fmukf.fleet.cluster import fleet_client


def _listening(process: psutil.Process) -> set[str]:
    return {c.laddr.ip for c in process.net_connections(kind="inet")
            if c.status == psutil.CONN_LISTEN}


def test_the_local_cluster_and_its_dashboard_listen_on_loopback_only():
    with fleet_client(workers=1) as client:
        info = client.scheduler_info()
        me = psutil.Process()
        workers = [w for w in me.children(recursive=True) if w.is_running()]
        addresses = _listening(me)   # the scheduler and its dashboard run in this process
        for worker in workers:
            addresses |= _listening(worker)
        assert info["address"].startswith("tcp://127.0.0.1:")
        assert all(w.startswith("tcp://127.0.0.1:") for w in info["workers"])
    assert addresses, "no listening socket found"
    assert all(ipaddress.ip_address(a).is_loopback for a in addresses), addresses
