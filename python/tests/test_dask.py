"""smlm.dask on a 2-worker LocalCluster: the same localizations as the CLI
on the same movie, a worker killed mid-run recovered, clear refusals."""

import os
import time

import numpy as np
import pytest

import smlm
from conftest import cli_table

da = pytest.importorskip("dask.array")
distributed = pytest.importorskip("distributed")
import smlm.dask  # noqa: E402


@pytest.fixture(scope="module")
def movie2000(tmp_path_factory):
    d = tmp_path_factory.mktemp("sim2000")
    return smlm.simulate(d / "s", frames=2000, size="64x64", seed=21)


@pytest.fixture(scope="module")
def client():
    cluster = distributed.LocalCluster(n_workers=2, threads_per_worker=1, processes=True, dashboard_address=None)
    c = distributed.Client(cluster)
    yield c
    c.close()
    cluster.close()


def as_dask(path, chunk):
    """The movie read chunk by chunk on the workers (smlm.dask.imread)."""
    a = smlm.dask.imread(path, chunk_frames=chunk)
    assert a.chunks[0][0] == chunk and a.dtype == np.uint16
    return a


def assert_same(df, ref):
    assert len(df) == len(ref) > 1000
    np.testing.assert_array_equal(df["frame"].to_numpy(), ref["frame"])
    for c in ("x [nm]", "y [nm]"):
        assert np.max(np.abs(df[c].to_numpy() - ref[c])) <= 1e-6, c
    np.testing.assert_array_equal(df["id"].to_numpy(), np.arange(1, len(df) + 1))


def test_two_workers_give_the_cli_table(movie2000, client, cli, tmp_path):
    cam = smlm.Camera.load(movie2000["camera"])
    ref = cli_table(cli, movie2000["movie"], movie2000["camera"], tmp_path / "cli", "--pixel-size", 70)
    t0 = time.perf_counter()
    lazy = smlm.dask.localize(as_dask(movie2000["movie"], 250), cam, 70)
    df = lazy.compute().reset_index(drop=True)
    df["id"] = np.arange(1, len(df) + 1)
    t_lazy = time.perf_counter() - t0
    assert_same(df, ref)
    # Another chunking, and an in-memory dask array (any source will do).
    assert_same(smlm.dask.localize(as_dask(movie2000["movie"], 300), cam, 70, compute=True), ref)
    mem = da.from_array(smlm.read_movie(movie2000["movie"]), chunks=(400, -1, -1))
    assert_same(smlm.dask.localize(mem, cam, 70, compute=True), ref)
    print(f"2 workers: {len(df)} localizations in {t_lazy:.2f} s")


def test_a_killed_worker_is_recovered(movie2000, client):
    cam = smlm.Camera.load(movie2000["camera"])
    ref = smlm.localize(str(movie2000["movie"]), cam)

    def slow(block):
        time.sleep(0.4)
        return block

    arr = as_dask(movie2000["movie"], 100).map_blocks(slow, dtype=np.uint16)
    fut = client.compute(smlm.dask.localize(arr, cam, 70))
    time.sleep(1.5)
    victim = list(client.scheduler_info()["workers"])[0]
    try:
        client.run(os._exit, 1, workers=[victim])
    except Exception:
        pass  # the worker died before it could answer
    df = fut.result(timeout=120).reset_index(drop=True)
    df["id"] = np.arange(1, len(df) + 1)
    assert_same(df, ref)


def test_refusals():
    cam = smlm.Camera.uniform(64, 64, 100.0, 1.5, 0.5)
    arr = da.zeros((100, 64, 64), dtype=np.uint16, chunks=(50, 32, 64))
    with pytest.raises(smlm.SmlmValueError, match="rechunk"):
        smlm.dask.localize(arr, cam, 70)
    with pytest.raises(ValueError, match="dask.array"):
        smlm.dask.localize(np.zeros((4, 64, 64), np.uint16), cam, 70)
    ok = da.zeros((100, 64, 64), dtype=np.uint16, chunks=(50, 64, 64))
    with pytest.raises(ValueError, match="temporal"):
        smlm.dask.localize(ok, cam, 70, background="temporal:5")
