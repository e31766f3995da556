"""Bad input from Python raises a Python exception with the CLI's one-line
message; nothing crashes the interpreter."""

import numpy as np
import pytest

import smlm


@pytest.fixture(scope="module")
def cam(sim):
    return smlm.Camera.load(sim["camera"])


@pytest.fixture(scope="module")
def movie(sim):
    return smlm.read_movie(sim["movie"])[:10]


def one_line(e):
    s = str(e.value)
    assert s and "\n" not in s
    return s


def test_bad_movies(cam, movie):
    with pytest.raises(smlm.SmlmValueError) as e:
        smlm.localize(movie.astype(np.complex64), cam, 70)
    assert "dtype" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.localize(movie[None], cam, 70)
    assert "4-D" in one_line(e)
    with pytest.raises(ValueError):
        smlm.localize(np.zeros(5, np.uint16), cam, 70)
    with pytest.raises(ValueError):
        smlm.localize(movie.astype(">u2"), cam, 70)
    with pytest.raises(ValueError):
        smlm.localize(42, cam, 70)
    with pytest.raises(ValueError) as e:
        smlm.localize([movie[0], movie[1][:5]], cam, 70)
    assert "frame 1" in one_line(e)
    with pytest.raises(ValueError):
        smlm.localize(movie[:0], cam, 70)
    with pytest.raises(FileNotFoundError):
        smlm.localize("/no/such/movie.tif", cam)
    with pytest.raises(smlm.SmlmError):
        smlm.localize(movie, cam)  # no pixel size for an array


def test_closed_file(cam, tmp_path):
    f = open(tmp_path / "x.bin", "wb")
    f.close()
    with pytest.raises(ValueError):
        smlm.localize(f, cam, 70)


def test_mismatched_maps(cam, movie):
    small = smlm.Camera.uniform(16, 16, 100.0, 1.5, 0.5)
    with pytest.raises(ValueError) as e:
        smlm.localize(movie, small, 70)
    assert "not covered" in one_line(e) or "camera" in one_line(e)
    big = movie[:, :32, :32]
    with pytest.raises(ValueError) as e:
        smlm.localize(big, cam, 70)
    assert "roi_origin" in one_line(e) or "--roi-origin" in one_line(e)
    t = smlm.localize(big, cam, 70, roi_origin=(16, 16))
    assert len(t) >= 0
    with pytest.raises(ValueError):
        smlm.localize(big, cam, 70, roi_origin=(60, 60))


def test_bad_options(cam, movie):
    with pytest.raises(ValueError) as e:
        smlm.localize(movie, cam, 70, threshold="abc")
    assert "'threshold'" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.localize(movie, cam, 70, no_such_option=1)
    assert "no_such_option" in one_line(e)
    with pytest.raises(ValueError):
        smlm.localize(movie, cam, -70)
    with pytest.raises(ValueError):
        smlm.localize(movie, cam, 70, out="x.csv")
    with pytest.raises(ValueError):
        smlm.localize(movie, "not a camera dir")
    with pytest.raises(FileNotFoundError):
        smlm.Camera.load("/no/such/camera")
    with pytest.raises(FileNotFoundError):
        smlm.read_table("/no/such/table.csv")
    with pytest.raises(ValueError):
        smlm.Camera.from_dark(np.zeros((1, 8, 8), np.uint16), gain=0.5)
    with pytest.raises(ValueError):
        smlm.Camera.from_dark(np.zeros((4, 8, 8), np.uint16), gain=-1)
    with pytest.raises(ValueError):
        smlm.crlb(-5, 10, 100)
    with pytest.raises(ValueError):
        smlm.Camera._from_bytes(b"not a camera")


def test_options_by_name_follow_the_command_lines_rules(cam, movie, tmp_path):
    # Keywords become the run layer's specs by name, with the CLI's rules:
    # an option that needs another, an unknown one, a flag given a value.
    with pytest.raises(ValueError) as e:
        smlm.localize(movie, cam, 70, max_emitters=4)
    assert "'multi_emitter'" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.localize(movie, cam, 70, uncorrected="yes")
    assert "'uncorrected'" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.simulate(tmp_path / "s", no_such_option=1)
    assert "no_such_option" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.simulate(tmp_path / "s", size="64by64")
    assert "'size'" in one_line(e)
    with pytest.raises(ValueError) as e:
        smlm.crlb(1000, 10, 100, sigmaa=120)
    assert "sigmaa" in one_line(e)
    assert not (tmp_path / "s").exists()


def test_simulate_is_the_commands(cli, tmp_path):
    # smlm.simulate and `smlm simulate` with the same options write the same movie.
    opts = dict(frames=20, size="48x40", seed=5, photons="500:2000", layout="random", density=6)
    py = smlm.simulate(tmp_path / "py", **opts)
    args = []
    for k, v in opts.items():
        args += ["--" + k.replace("_", "-"), str(v)]
    cli("simulate", "--out", tmp_path / "cli", *args)
    assert py["movie"].read_bytes() == (tmp_path / "cli" / "movie.tif").read_bytes()
    assert py["truth"].read_bytes() == (tmp_path / "cli" / "truth.csv").read_bytes()
    # sigma instead of the FWHM: the same bound as the FWHM it implies.
    a = smlm.crlb(1000, 10, 100, sigma=300 / 2.354820045)
    b = smlm.crlb(1000, 10, 100, psf_fwhm=300)
    assert a["x [nm]"] == pytest.approx(b["x [nm]"], rel=1e-9)
