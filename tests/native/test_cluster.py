"""splatray.cluster's checks at a job's start: the output folder as every worker sees it, the worker resource,
the local:N form."""

from __future__ import annotations

import socket

import pytest

pytest.importorskip("distributed", reason="splatray.cluster needs Dask distributed (requirements.txt)")

import splatray_dask  # noqa: E402
from splatray import cluster  # noqa: E402


def test_a_worker_that_does_not_see_the_folder_is_told_why(tmp_path):
    problem = splatray_dask.probe_folder(str(tmp_path), ".splatray-probe-missing")
    assert f"does not see {tmp_path}" in problem and socket.gethostname() in problem
    (tmp_path / "marker").write_bytes(b"")
    assert splatray_dask.probe_folder(str(tmp_path), "marker") is None
    assert sorted(p.name for p in tmp_path.iterdir()) == ["marker"]  # the probe file is gone


def test_the_folder_check_on_a_cluster(tmp_path):
    from distributed import Client, LocalCluster
    with LocalCluster(n_workers=1, processes=False, dashboard_address=None) as local, Client(local) as client:
        cluster.check_folder(client, tmp_path / "out")  # every worker sees and writes it
        assert list((tmp_path / "out").iterdir()) == []
        with pytest.raises(cluster.ClusterError, match="--resources splatray=1"):
            cluster.check_slots(client, "tcp://example:8786")  # its worker offers no slot


def test_local_n_must_be_a_count():
    with pytest.raises(cluster.ClusterError, match="local:0"):
        with cluster.connect("local:0"):
            pass
