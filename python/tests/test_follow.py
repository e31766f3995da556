"""`smlm localize --follow` on a TIFF that Python's tifffile is writing, as
an acquisition script writes it: one `write(frame[None], contiguous=False)`
and a flush per frame. tifffile links each page before writing its
directory (it writes the pixels first), so a look at the growing end sees
directories that are zeros or half there: those are pages not yet written."""

import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

import smlm
from conftest import smlm_bin

tifffile = pytest.importorskip("tifffile")

WRITER = r"""
import sys, time
import numpy as np, tifffile
src, dst, fps, ready = sys.argv[1], sys.argv[2], float(sys.argv[3]), sys.argv[4]
frames = tifffile.imread(src)
with open(dst, "wb") as fh:
    with tifffile.TiffWriter(fh, bigtiff=True) as tw:
        t0 = time.perf_counter()
        for i, f in enumerate(frames):
            tw.write(f[None], contiguous=False)
            fh.flush()
            if i == 0:
                open(ready, "w").close()
            wait = t0 + (i + 1) / fps - time.perf_counter()
            if wait > 0:
                time.sleep(wait)
"""


def follow_once(movie, camera, tmp, k, fps=200):
    grow = tmp / f"growing{k}.tif"
    ready = tmp / f"ready{k}"
    writer = subprocess.Popen([sys.executable, "-c", WRITER, str(movie), str(grow), str(fps), str(ready)])
    while not ready.exists():
        assert writer.poll() is None, "the writer stopped before its first frame"
        time.sleep(0.005)
    out = tmp / f"live{k}.csv"
    live = subprocess.run(
        [smlm_bin(), "localize", str(grow), "--camera", str(camera), "--pixel-size", "70",
         "--follow", "--idle", "1", "--out", str(out)],
        capture_output=True, text=True,
    )
    assert writer.wait() == 0
    assert live.returncode == 0, live.stderr
    plain = tmp / f"plain{k}.csv"
    r = subprocess.run(
        [smlm_bin(), "localize", str(grow), "--camera", str(camera), "--pixel-size", "70", "--out", str(plain)],
        capture_output=True, text=True,
    )
    assert r.returncode == 0, r.stderr
    return out.read_bytes(), plain.read_bytes(), live.stderr


def test_follow_a_movie_that_tifffile_writes(sim, tmp_path):
    if smlm_bin() is None:
        pytest.skip("the smlm binary is not built (cargo build --release)")
    movie = tmp_path / "source.tif"
    # 200 frames of 64×64 px, as uint16 pages of their own.
    tifffile.imwrite(movie, smlm.read_movie(sim["movie"]).astype(np.uint16))
    for k in range(3):
        live, plain, err = follow_once(movie, sim["camera"], tmp_path, k)
        assert live == plain, f"run {k}: the live table differs from the plain run's\n{err}"
        assert live.count(b"\n") > 200, err
        assert "live: ended" in err, err
