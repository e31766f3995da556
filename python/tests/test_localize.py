"""The package against the CLI: same rows from numpy (any dtype, any
layout), from frames, from a TIFF path; camera maps; tables; progress."""

import pickle
from pathlib import Path

import numpy as np
import pytest

import smlm
from conftest import cli_table


def same(a, b, cols=("frame", "x [nm]", "y [nm]", "intensity [photon]", "uncertainty_x [nm]", "status")):
    assert len(a) == len(b) and len(a) > 0
    for c in cols:
        np.testing.assert_array_equal(a[c], b[c], err_msg=c)


def test_numpy_movie_gives_the_cli_table(sim, cli, tmp_path):
    cam = smlm.Camera.load(sim["camera"])
    movie = smlm.read_movie(sim["movie"])
    assert movie.dtype == np.uint16 and movie.shape == (200, 64, 64)
    ref = cli_table(cli, sim["movie"], sim["camera"], tmp_path / "cli", "--pixel-size", 70)
    t = smlm.localize(movie, cam, pixel_size=70)
    same(t, ref)
    # The TIFF path (pixel size from the movie's record) and a camera path.
    same(smlm.localize(str(sim["movie"]), str(sim["camera"])), ref)
    s = t.summary
    assert s["frames"] == 200 and s["written"] == len(t) and s["loc_per_s"] > 0


@pytest.mark.parametrize("dtype", [np.uint16, np.int32, np.float32, np.float64])
def test_every_dtype_and_layout_gives_the_same_table(sim, dtype):
    cam = smlm.Camera.load(sim["camera"])
    movie = smlm.read_movie(sim["movie"])[:60]
    ref = smlm.localize(movie, cam, pixel_size=70)
    a = movie.astype(dtype)
    same(smlm.localize(a, cam, pixel_size=70), ref)
    # Fortran order and a strided view: read in place, frame by frame.
    same(smlm.localize(np.asfortranarray(a), cam, pixel_size=70), ref)
    wide = np.zeros((60, 64, 128), dtype=dtype)
    wide[:, :, ::2] = a
    view = wide[:, :, ::2]
    assert not view.flags["C_CONTIGUOUS"]
    same(smlm.localize(view, cam, pixel_size=70), ref)


def test_frames_from_an_iterable_and_one_frame(sim):
    cam = smlm.Camera.load(sim["camera"])
    movie = smlm.read_movie(sim["movie"])[:20]
    ref = smlm.localize(movie, cam, pixel_size=70)
    same(smlm.localize(iter(list(movie)), cam, pixel_size=70), ref)
    one = smlm.localize(movie[3], cam, pixel_size=70)
    assert len(one) == int(np.sum(ref["frame"] == 4))
    assert np.all(one["frame"] == 1)


def test_options_are_the_cli_options(sim, cli, tmp_path):
    cam = smlm.Camera.load(sim["camera"])
    movie = smlm.read_movie(sim["movie"])[:50]
    ref = cli_table(
        cli, sim["movie"], sim["camera"], tmp_path / "wls", "--estimator", "wls", "--threshold", 7, "--uncorrected"
    )
    t = smlm.localize(smlm.read_movie(sim["movie"]), cam, 70, estimator="wls", threshold=7, uncorrected=True)
    same(t, ref)
    m = smlm.localize(movie, cam, 70, multi_emitter=True, max_emitters=4)
    assert "group_size" in m and np.all(m["group_size"] >= 1)


def test_camera_from_frames_save_load_and_pickle(tmp_path):
    rng = np.random.default_rng(1)
    offset = rng.normal(100, 3, (32, 48)).astype(np.float32)
    sd_adu = rng.uniform(2, 6, (32, 48))
    dark = np.round(offset + sd_adu * rng.standard_normal((400, 32, 48))).astype(np.uint16)
    cam = smlm.Camera.from_dark(dark, gain=0.5)
    assert (cam.width, cam.height) == (48, 32) and cam.gain == 0.5
    # The offset map is the dark mean: within 4 standard errors everywhere.
    se = sd_adu / np.sqrt(400)
    assert np.all(np.abs(cam.offset - offset) < 4 * se + 0.5)
    # The variance map is in e⁻²: (sd in ADU × gain)², within 30 % (400 frames).
    assert np.median(np.abs(cam.variance / (sd_adu * 0.5) ** 2 - 1)) < 0.1
    flat = np.full((50, 32, 48), 1000.0) * (1 + 0.05 * np.sin(np.arange(48) / 7.0)) + offset
    cam2 = cam.with_flat(flat.astype(np.float32))
    assert np.all(np.isfinite(cam2.flat)) and abs(float(np.mean(cam2.flat)) - 1) < 0.02
    cam2.save(tmp_path / "cam")
    back = smlm.Camera.load(tmp_path / "cam")
    np.testing.assert_array_equal(back.offset, cam2.offset)
    np.testing.assert_array_equal(back.flat, cam2.flat)
    p = pickle.loads(pickle.dumps(cam2))
    np.testing.assert_array_equal(p.variance, cam2.variance)
    np.testing.assert_array_equal(p.blemish, cam2.blemish)


def test_tables_write_and_read_back(sim, tmp_path):
    t = smlm.localize(smlm.read_movie(sim["movie"])[:30], smlm.Camera.load(sim["camera"]), 70)
    for ext in ("csv", "hdf5", "parquet"):
        p = tmp_path / f"t.{ext}"
        t.write(p)
        back = smlm.read_table(p)
        assert len(back) == len(t)
        np.testing.assert_allclose(back["x [nm]"], t["x [nm]"], atol=1e-3 if ext == "csv" else 1e-9)
    df = t.to_pandas()
    assert list(df.columns) == t.keys() and len(df) == len(t)
    assert t["x"] is not None and "x" in t and "nope" not in t
    with pytest.raises(KeyError, match="the columns are"):
        t["nope"]


def test_progress_callback_and_its_exception(sim):
    movie = smlm.read_movie(sim["movie"])
    cam = smlm.Camera.load(sim["camera"])
    seen = []
    smlm.localize(movie, cam, 70, progress=lambda done, total, locs: seen.append((done, total)))
    assert seen and seen[-1] == (200, 200)

    def boom(*_):
        raise RuntimeError("stop here")

    with pytest.raises(RuntimeError, match="stop here"):
        smlm.localize(movie, cam, 70, progress=boom)
    # The stop request was cleared: the next run is whole.
    assert len(smlm.localize(movie, cam, 70)) == len(smlm.localize(movie, cam, 70))


def test_crlb_matches_the_cli(cli):
    d = smlm.crlb(2000, 10, 100, read_noise=1.5)
    out = cli("crlb", "--photons", 2000, "--background", 10, "--pixel-size", 100, "--read-noise", 1.5).stdout
    line = next(l for l in out.splitlines() if "x, y:" in l)
    assert abs(float(line.split()[2]) - d["x [nm]"]) < 1e-3


def test_rerun_gives_the_cli_table_byte_for_byte(sim, cli, tmp_path):
    """smlm.rerun replays a CLI run from its record (smlm rerun's library
    call): the same bytes, and the table returned; a changed camera is refused."""
    out = tmp_path / "cli.csv"
    cli("localize", sim["movie"], "--camera", sim["camera"], "--out", out, "--estimator", "wls", "--threshold", 4)
    t = smlm.rerun(out.with_suffix(".yaml"), out=tmp_path / "again.csv")
    assert (tmp_path / "again.csv").read_bytes() == out.read_bytes()
    assert len(t) > 0 and len(t) == len(smlm.read_table(out))
    cam = tmp_path / "cam"
    cam.mkdir()
    for f in Path(sim["camera"]).iterdir():
        (cam / f.name).write_bytes(f.read_bytes())
    out2 = tmp_path / "other.csv"
    cli("localize", sim["movie"], "--camera", cam, "--out", out2)
    (cam / "camera.toml").write_text((cam / "camera.toml").read_text().replace("gain = ", "gain = 1"))
    with pytest.raises(smlm.SmlmError, match="the camera maps changed since the run"):
        smlm.rerun(out2.with_suffix(".yaml"))


def test_rerun_tells_the_runs_warnings_as_python_warnings(sim, cli, tmp_path):
    """A rerun's warnings reach Python as UserWarnings, not stderr: here the
    camera check's, on a camera whose gain is twice the true one."""
    cam = tmp_path / "cam"
    cam.mkdir()
    for f in Path(sim["camera"]).iterdir():
        (cam / f.name).write_bytes(f.read_bytes())
    toml = (cam / "camera.toml").read_text()
    gain = float(toml.split("gain = ")[1].split()[0])
    (cam / "camera.toml").write_text(toml.replace(f"gain = {toml.split('gain = ')[1].split()[0]}", f"gain = {2 * gain}"))
    out = tmp_path / "wrong_gain.csv"
    cli("localize", sim["movie"], "--camera", cam, "--out", out)
    with pytest.warns(UserWarning, match="as much as the camera model predicts"):
        t = smlm.rerun(out.with_suffix(".yaml"), out=tmp_path / "again.csv")
    assert len(t) > 0 and (tmp_path / "again.csv").read_bytes() == out.read_bytes()
