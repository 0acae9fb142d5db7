"""The fleet's Dask client: a local cluster listens on this machine only (scheduler, workers
and the dashboard on the loopback interface, never on all interfaces); a scheduler address
is checked with one clear error, and a tls:// scheduler is reached with Dask's TLS
configuration."""

from __future__ import annotations

import ipaddress
import re
import shutil
import subprocess
import sys
import time
from pathlib import Path

import psutil
import pytest

from fmukf.fleet.cluster import ClusterError, fleet_client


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


@pytest.mark.parametrize("address, fragment", [
    ("notanaddress", "is not [tcp:// or tls://]HOST:PORT"),
    ("", "the scheduler address is empty"),
    ("tcp://127.0.0.1", "is not [tcp:// or tls://]HOST:PORT"),
    ("ucx://127.0.0.1:8786", "ucx:// is not supported"),
    ("tls://127.0.0.1:8786", "has no client certificate: set distributed.comm.tls.ca-file"),
])
def test_a_bad_scheduler_address_is_one_clear_error(address, fragment):
    with pytest.raises(ClusterError) as caught:
        with fleet_client(scheduler=address):
            pass
    assert fragment in str(caught.value) and "\n" not in str(caught.value)


def _self_signed(folder: Path) -> tuple[str, str]:
    cert, key = folder / "cert.pem", folder / "key.pem"
    subprocess.run(["openssl", "req", "-x509", "-newkey", "rsa:2048", "-nodes", "-keyout", key,
                    "-out", cert, "-days", "1", "-subj", "/CN=fmukf-test"], check=True,
                   capture_output=True, timeout=60)
    return str(cert), str(key)


@pytest.mark.skipif(shutil.which("openssl") is None, reason="needs openssl to make a certificate")
def test_a_tls_scheduler_is_reached_with_dask_tls_configuration(tmp_path):
    import dask

    cert, key = _self_signed(tmp_path)
    tls = ["--tls-ca-file", cert, "--tls-cert", cert, "--tls-key", key]
    dask_cli = [sys.executable, "-m", "dask"]
    scheduler = subprocess.Popen([*dask_cli, "scheduler", "--host", "127.0.0.1", "--port", "0",
                                  "--protocol", "tls", "--no-dashboard", *tls], cwd=tmp_path,
                                 stdout=subprocess.DEVNULL, stderr=subprocess.PIPE, text=True)
    procs = [scheduler]
    try:
        address, deadline = None, time.monotonic() + 60
        while address is None and time.monotonic() < deadline:
            found = re.search(r"Scheduler at:\s+(tls://\S+)", scheduler.stderr.readline())
            address = found.group(1) if found else None
        assert address, "the TLS scheduler did not start"
        procs.append(subprocess.Popen([*dask_cli, "worker", address, "--nthreads", "1",
                                       "--no-dashboard", *tls], cwd=tmp_path,
                                      stdout=subprocess.DEVNULL, stderr=subprocess.DEVNULL))
        config = {"distributed.comm.tls.ca-file": cert, "distributed.comm.tls.client.cert": cert,
                  "distributed.comm.tls.client.key": key}
        with dask.config.set(config):   # a loaded machine starts the worker slowly
            from distributed import Client

            with Client(address, timeout=60) as waiting:
                waiting.wait_for_workers(1, timeout=120)
        with dask.config.set(config), fleet_client(scheduler=address) as client:
            assert client.submit(sum, [1, 2, 3]).result(timeout=30) == 6
            assert client.scheduler_info()["address"] == address
    finally:
        for p in reversed(procs):
            p.terminate()
        for p in procs:
            try:
                p.wait(10)
            except subprocess.TimeoutExpired:
                p.kill()
