"""``mela sweep`` on a simulated two-node Ray cluster (``ray.cluster_utils.Cluster``, two nodes
of 2 CPUs on this machine): each run declares 2 CPUs, so the two runs land one on each node,
and the driver connects by address as ``--address`` does."""

from __future__ import annotations

import json
from pathlib import Path
from typing import Any

import pytest
from helpers_train import TINY


@pytest.fixture(scope="module")
def cluster() -> Any:
    ray = pytest.importorskip("ray", reason="ray not installed: pip install 'mela[cluster]'")
    from ray.cluster_utils import Cluster

    if ray.is_initialized():
        ray.shutdown()
    c = Cluster(initialize_head=True, head_node_args={"num_cpus": 2, "include_dashboard": False})
    c.add_node(num_cpus=2)
    c.wait_for_nodes()
    yield c
    ray.shutdown()
    c.shutdown()


def test_runs_land_on_both_nodes(cluster: Any, tmp_path: Path) -> None:
    import ray

    from melacli.sweep.folder import open_sweep
    from melacli.sweep.runner import run_sweep
    from melacli.sweep.spec import make_spec

    spec = make_spec(
        {
            "command": "pretrain",
            "stage": "fall-recovery",
            "seeds": [0, 1],
            "overrides": [*TINY, "train.total_samples=200"],
        }
    )
    res = run_sweep(open_sweep(tmp_path / "sw", spec), address=cluster.address, poll_s=0.2)
    assert not res.interrupted and {r.state for r in res.runs} == {"finished"}
    assert not ray.is_initialized()  # the runner joined the cluster and left it
    status = [json.loads(p.read_text()) for p in sorted((tmp_path / "sw" / "status").iterdir())]
    nodes = {n.node_id for n in cluster.list_all_nodes()}
    assert {s["node_id"] for s in status} == nodes and len(nodes) == 2
