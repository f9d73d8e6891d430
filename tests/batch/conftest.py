"""A Dask cluster on 127.0.0.1 that several engine tests share: starting one costs seconds."""

from __future__ import annotations

import pytest
from distributed import LocalCluster


@pytest.fixture(scope="package")
def shared_cluster():
    with LocalCluster(
        n_workers=2, threads_per_worker=1, processes=True, host="127.0.0.1", dashboard_address="127.0.0.1:0"
    ) as cluster:
        yield cluster.scheduler_address
