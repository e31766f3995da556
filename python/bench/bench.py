"""The Python package against the CLI on the same movie, and smlm.dask on
1 and 2 local workers: prints loc/s and ratios (nothing is asserted).

    python python/bench/bench.py [--frames 1000] [--size 512] [--dir DIR]

Needs the `smlm` binary (target/release/smlm, or SMLM_BIN) and the
package installed with its test extras (`pip install ./python[test]`).
"""

import argparse
import os
import re
import subprocess
import tempfile
import time
from pathlib import Path

import numpy as np

import smlm
import smlm.dask

REPO = Path(__file__).resolve().parents[2]


def cli_run(binary, movie, camera, out, threads):
    t0 = time.perf_counter()
    r = subprocess.run(
        [binary, "localize", str(movie), "--camera", str(camera), "--pixel-size", "70", "--threads", str(threads), "--out", str(out)],
        capture_output=True, text=True, check=True,
    )
    wall = time.perf_counter() - t0
    m = re.search(r"; ([\d.]+) s, \d+ frames/s, (\d+) loc/s", r.stderr)
    return float(m.group(1)), float(m.group(2)), wall


def main():
    ap = argparse.ArgumentParser()
    ap.add_argument("--frames", type=int, default=1000)
    ap.add_argument("--size", type=int, default=512)
    ap.add_argument("--dir")
    ap.add_argument("--repeats", type=int, default=3)
    a = ap.parse_args()
    binary = os.environ.get("SMLM_BIN", str(REPO / "target" / "release" / "smlm"))
    d = Path(a.dir or tempfile.mkdtemp(prefix="smlm-pybench-"))
    if not (d / "movie.tif").exists():
        smlm.simulate(d, frames=a.frames, size=f"{a.size}x{a.size}", spacing=64, photons="500:5000", seed=5)
    cam = smlm.Camera.load(d / "camera")
    movie = smlm.read_movie(d / "movie.tif")
    print(f"movie: {movie.shape[0]} frames of {movie.shape[2]}×{movie.shape[1]} px ({movie.nbytes / 1e6:.0f} MB, uint16)")

    for threads in (2, 1):
        cli, py = [], []
        for _ in range(a.repeats):
            cli.append(cli_run(binary, d / "movie.tif", d / "camera", d / "cli.csv", threads))
            t0 = time.perf_counter()
            t = smlm.localize(movie, cam, 70, threads=threads)
            py.append((t.summary["seconds"], t.summary["loc_per_s"], time.perf_counter() - t0))
        c = max(cli, key=lambda r: r[1])
        p = max(py, key=lambda r: r[1])
        print(
            f"{threads} thread(s), best of {a.repeats}: CLI {c[1]:.0f} loc/s ({c[2]:.2f} s wall with CSV), "
            f"Python on numpy {p[1]:.0f} loc/s ({p[2]:.2f} s wall); Python/CLI {p[1] / c[1]:.3f}"
        )

    import distributed

    cli1 = cli_run(binary, d / "movie.tif", d / "camera", d / "cli.csv", 1)
    for workers in (1, 2):
        with distributed.LocalCluster(n_workers=workers, threads_per_worker=1, processes=True, dashboard_address=None) as cl, distributed.Client(cl):
            arr = smlm.dask.imread(d / "movie.tif", chunk_frames=200)
            best = None
            for _ in range(a.repeats):
                t0 = time.perf_counter()
                df = smlm.dask.localize(arr, cam, 70, compute=True)
                s = time.perf_counter() - t0
                best = s if best is None else min(best, s)
            print(f"dask, {workers} worker(s) × 1 thread: {len(df)} localizations in {best:.2f} s ({len(df) / best:.0f} loc/s wall, each chunk read on its worker); CLI 1 thread {cli1[2]:.2f} s wall")


if __name__ == "__main__":
    main()
