"""Shared fixtures: a small simulated movie (the `smlm simulate` of the
Python package) and the `smlm` binary built by cargo, to compare against."""

import os
import shutil
import subprocess
from pathlib import Path

import pytest

import smlm

REPO = Path(__file__).resolve().parents[2]


def smlm_bin():
    """The CLI built by cargo (tests/run.sh builds it), or `smlm` on PATH."""
    env = os.environ.get("SMLM_BIN")
    if env:
        return env
    for p in (REPO / "target" / "release" / "smlm", REPO / "target" / "debug" / "smlm"):
        if p.exists():
            return str(p)
    return shutil.which("smlm")


@pytest.fixture(scope="session")
def cli():
    b = smlm_bin()
    if b is None:
        pytest.skip("the smlm binary is not built (cargo build --release)")

    def run(*args):
        r = subprocess.run([b, *map(str, args)], capture_output=True, text=True)
        assert r.returncode == 0, r.stderr
        return r

    return run


@pytest.fixture(scope="session")
def sim(tmp_path_factory):
    """200 frames of 64×64 px (70 nm pixels), camera maps and truth."""
    d = tmp_path_factory.mktemp("sim")
    return smlm.simulate(d / "s", frames=200, size="64x64", seed=11)


def cli_table(cli, movie, camera, out, *opts):
    """`smlm localize` on a TIFF, read back bit-exact (Parquet, else HDF5)."""
    out = Path(out)
    b = smlm_bin()
    for ext in (".parquet", ".hdf5"):
        path = out.with_suffix(ext)
        r = subprocess.run(
            [b, "localize", str(movie), "--camera", str(camera), "--out", str(path), *map(str, opts)],
            capture_output=True,
            text=True,
        )
        if r.returncode == 0:
            return smlm.read_table(path)
        assert "parquet" in r.stderr, r.stderr
    raise AssertionError("the CLI wrote neither .parquet nor .hdf5")
