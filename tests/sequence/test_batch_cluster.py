"""render-seq on an existing Ray cluster (``--ray-address``): a local cluster started here."""

from __future__ import annotations

import numpy as np
import pytest

from mixray.sequence.batch import render_sequence

from .test_batch import frames_of, opts, plain_sequence  # noqa: F401  (the fixture)


@pytest.mark.slow
def test_a_cluster_at_an_address_renders_what_serial_renders(plain_sequence, tmp_path):  # noqa: F811
    """A one-node cluster (ray.cluster_utils, one CPU) reached by its address renders frames
    0-1 bit-identically to this process, and the report names the runner. Slow: a cluster
    starts (~15 s) and its worker compiles the kernels."""
    import ray
    from ray.cluster_utils import Cluster

    ray.shutdown()
    cluster = Cluster(initialize_head=True, head_node_args={"num_cpus": 1, "include_dashboard": False})
    address = cluster.address
    try:
        scene = str(plain_sequence / "scene.toml")
        report = render_sequence(scene, str(tmp_path / "cluster"), opts(workers=1, ray_address=address, frames="0:2"))
    finally:
        ray.shutdown()
        cluster.shutdown()
    serial = render_sequence(scene, str(tmp_path / "serial"), opts(frames="0:2"))
    assert report["failed"] == [] == serial["failed"]
    assert report["runner"] == f"ray {address}"
    a, b = frames_of(tmp_path / "serial"), frames_of(tmp_path / "cluster")
    assert sorted(a) == sorted(b) == ["frame_000000.exr", "frame_000001.exr"]
    for name in a:
        for channel in a[name]:
            assert np.array_equal(a[name][channel], b[name][channel]), (name, channel)
