#!/usr/bin/env python3
"""Picasso 0.11.3 vs smlm on the same simulated sCMOS movie, in the same run.

Run with the interpreter of bench/.venv (made by bench/setup_picasso.sh):

    bench/.venv/bin/python bench/compare_picasso.py --sim bench/data/dev

DIR (--sim) is a directory written by `smlm simulate`: movie.tif, truth.csv
and camera/ (camera.toml, offset.tif, variance.tif, flatfield.tif).

What it does, in order:
  1. reads the truth, the camera maps and the movie (tifffile);
  2. Picasso: builds its sCMOS calibration from our maps, warms up numba's JIT
     on a few frames (not timed), picks the minimum net gradient by F1 on the
     first frames unless --min-ng is given, then times identify and fit
     (gausslq and gaussmle, sCMOS calibration and scalar camera), best of
     --repeats;
  3. smlm: runs `smlm localize` (WLS and MLE) as a subprocess, wall-clock
     timed, best of --repeats, with the peak RSS of the child;
  4. scores every method the same way against truth.csv and prints a Markdown
     table plus speed and accuracy ratios; writes everything to DIR/compare.json.

Coordinates: smlm and the truth put pixel (row r, column c) at
((c + 0.5)·p, (r + 0.5)·p) nm; Picasso puts pixel centres at integers
(x = column), so x_nm = (x + 0.5)·p. Picasso frames are 0-based, smlm's and
the truth's 1-based.
"""

from __future__ import annotations

import argparse
import contextlib
import hashlib
import json
import math
import os
import platform
import re
import resource
import shutil
import subprocess
import sys
import time
import tomllib
from pathlib import Path

BENCH_DIR = Path(__file__).resolve().parent
WORK_DIR = BENCH_DIR / ".work"

# Picasso writes ~/.picasso (settings, plugins, a SQLite db) on import and
# numba writes its cache next to the package unless told otherwise: keep both
# inside bench/.work. This must happen before picasso is imported.
(WORK_DIR / "home").mkdir(parents=True, exist_ok=True)
(WORK_DIR / "numba_cache").mkdir(parents=True, exist_ok=True)
os.environ["HOME"] = str(WORK_DIR / "home")
os.environ["NUMBA_CACHE_DIR"] = str(WORK_DIR / "numba_cache")

import numpy as np  # noqa: E402
import pandas as pd  # noqa: E402
import tifffile  # noqa: E402
from scipy.special import erf  # noqa: E402
from scipy.spatial import cKDTree  # noqa: E402

# Variance (e⁻²) smlm gives a blemish pixel: no weight in any fit. Used for
# Picasso too, so both tools see the same bad pixels.
BLEMISH_VARIANCE_E2 = 1e8
# smlm's default PSF and fit ROI (README: --psf-fwhm 230, --roi-half-size 5).
SMLM_PSF_FWHM_NM = 230.0
CRLB_ROI_HALF = 5


def log(msg: str) -> None:
    """Progress goes to stderr so that stdout is just the report."""
    print(msg, file=sys.stderr, flush=True)


# --------------------------------------------------------------------------
# Inputs
# --------------------------------------------------------------------------


def read_truth(path: Path) -> pd.DataFrame:
    """truth.csv: "frame" (1-based), "x [nm]", "y [nm]", "photons", "background"."""
    t = pd.read_csv(path)
    return t.rename(
        columns={"x [nm]": "x_nm", "y [nm]": "y_nm"}
    ).reset_index(drop=True)


def read_camera(cam_dir: Path, shape: tuple[int, int]) -> dict:
    """The smlm camera directory as arrays: gain (e⁻/ADU, scalar), offset
    (ADU), variance (e⁻²), flat (multiplier); blemish pixels get the variance
    smlm gives them. Scalar-only cameras (no map files) become uniform maps."""
    meta = tomllib.loads((cam_dir / "camera.toml").read_text())
    gain = float(meta["gain"])

    def load_map(name: str, default: float | None) -> np.ndarray:
        p = cam_dir / f"{name}.tif"
        if p.exists():
            a = tifffile.imread(p).astype(np.float64)
            if a.shape != shape:
                sys.exit(f"error: {p} is {a.shape}, the movie is {shape}")
            return a
        if default is None:
            sys.exit(f"error: {p} missing and camera.toml has no scalar for it")
        return np.full(shape, float(default))

    rn = meta.get("read_noise")
    offset = load_map("offset", meta.get("offset"))
    variance = load_map("variance", None if rn is None else float(rn) ** 2)
    flat = load_map("flatfield", 1.0)
    blemish_path = cam_dir / "blemish.tif"
    if blemish_path.exists():
        variance[tifffile.imread(blemish_path) != 0] = BLEMISH_VARIANCE_E2
    return {"gain": gain, "offset": offset, "variance_e2": variance, "flat": flat}


# --------------------------------------------------------------------------
# Scoring (identical for both tools)
# --------------------------------------------------------------------------


def match(truth: pd.DataFrame, frame, x_nm, y_nm, radius_nm: float):
    """One-to-one matching of localizations to truth within each frame,
    nearest pairs first, within radius_nm. Returns (truth index, loc index)
    arrays of the matched pairs.

    All frames are matched at once: each frame is shifted along x by a
    stride much larger than the field of view plus the radius, so no pair can
    cross frames, and one k-d tree query finds every candidate pair."""
    frame = np.asarray(frame, dtype=np.int64)
    x_nm = np.asarray(x_nm, dtype=np.float64)
    y_nm = np.asarray(y_nm, dtype=np.float64)
    if len(x_nm) == 0 or len(truth) == 0:
        return np.empty(0, np.int64), np.empty(0, np.int64)
    span = max(np.nanmax(np.abs(x_nm)), truth["x_nm"].abs().max())
    stride = 4.0 * span + 10.0 * radius_nm
    t_pts = np.column_stack(
        [truth["x_nm"].to_numpy() + truth["frame"].to_numpy() * stride,
         truth["y_nm"].to_numpy()]
    )
    ok = np.isfinite(x_nm) & np.isfinite(y_nm)
    l_idx = np.flatnonzero(ok)
    l_pts = np.column_stack([x_nm[ok] + frame[ok] * stride, y_nm[ok]])
    pairs = cKDTree(t_pts).sparse_distance_matrix(
        cKDTree(l_pts), radius_nm, output_type="ndarray"
    )
    order = np.argsort(pairs["v"], kind="stable")
    ti, li = pairs["i"][order], l_idx[pairs["j"][order]]
    t_used = np.zeros(len(truth), bool)
    l_used = np.zeros(len(x_nm), bool)
    mt, ml = [], []
    for a, b in zip(ti, li):  # greedy, nearest first
        if not t_used[a] and not l_used[b]:
            t_used[a] = l_used[b] = True
            mt.append(a)
            ml.append(b)
    return np.array(mt, np.int64), np.array(ml, np.int64)


def score(truth, frame, x_nm, y_nm, radius_nm, truth_crlb_x, own_crlb_x=None):
    """Recall, precision, RMSE and bias over matched pairs; the CRLB yardstick
    (sqrt(mean CRLB_x²) of the matched truths) and, if the tool reports a
    CRLB per localization, sqrt(mean crlb_x²) of its matched locs."""
    mt, ml = match(truth, frame, x_nm, y_nm, radius_nm)
    n_t, n_l, n_m = len(truth), len(x_nm), len(mt)
    dx = np.asarray(x_nm)[ml] - truth["x_nm"].to_numpy()[mt]
    dy = np.asarray(y_nm)[ml] - truth["y_nm"].to_numpy()[mt]
    recall = n_m / n_t if n_t else float("nan")
    precision = n_m / n_l if n_l else float("nan")
    out = {
        "n_truth": n_t,
        "n_locs": n_l,
        "n_matched": n_m,
        "recall": recall,
        "precision": precision,
        "f1": 2 * recall * precision / (recall + precision) if n_m else 0.0,
        "rmse_x_nm": float(np.sqrt(np.mean(dx**2))) if n_m else float("nan"),
        "rmse_y_nm": float(np.sqrt(np.mean(dy**2))) if n_m else float("nan"),
        "bias_x_nm": float(np.mean(dx)) if n_m else float("nan"),
        "bias_y_nm": float(np.mean(dy)) if n_m else float("nan"),
    }
    c = truth_crlb_x[mt]
    c = c[np.isfinite(c)]
    out["crlb_x_truth_nm"] = float(np.sqrt(np.mean(c**2))) if len(c) else float("nan")
    out["rmse_over_crlb_truth"] = out["rmse_x_nm"] / out["crlb_x_truth_nm"]
    if own_crlb_x is not None and n_m:
        oc = np.asarray(own_crlb_x, dtype=np.float64)[ml]
        oc = oc[np.isfinite(oc)]
        out["crlb_x_reported_nm"] = float(np.sqrt(np.mean(oc**2)))
        out["rmse_over_crlb_reported"] = out["rmse_x_nm"] / out["crlb_x_reported_nm"]
    return out, mt


def crlb_of_truth(truth, var_e2, pixel_nm, sigma_px, half=CRLB_ROI_HALF, chunk=8192):
    """Cramér–Rao bound on x (nm) for every true emitter, from its true
    position, photons and background: pixel-integrated Gaussian with x, y,
    photons, background and σ free, (2·half+1)² ROI on the emitter's pixel,
    Fisher information Σ ∂μ∂μᵀ / (μ + σ²_RN) with the per-pixel read-noise
    variance of the camera map (the model smlm fits and the bound
    `smlm crlb` prints). The same yardstick is used for every method."""
    h, w = var_e2.shape
    out = np.full(len(truth), np.nan)
    k = np.arange(-half, half + 1)
    s2 = math.sqrt(2.0) * sigma_px
    norm = 1.0 / (math.sqrt(2.0 * math.pi) * sigma_px)
    for start in range(0, len(truth), chunk):
        t = truth.iloc[start:start + chunk]
        x0 = t["x_nm"].to_numpy() / pixel_nm  # continuous px, pixel c = [c, c+1)
        y0 = t["y_nm"].to_numpy() / pixel_nm
        n = t["photons"].to_numpy()
        b = t["background"].to_numpy()
        cols = np.clip(np.floor(x0).astype(int)[:, None] + k, 0, w - 1)  # (m, s)
        rows = np.clip(np.floor(y0).astype(int)[:, None] + k, 0, h - 1)

        def axis(c, c0):
            """1-D pixel integrals of the Gaussian and their derivatives."""
            lo, hi = c - c0[:, None], c + 1 - c0[:, None]
            e = 0.5 * (erf(hi / s2) - erf(lo / s2))
            glo, ghi = np.exp(-lo**2 / s2**2), np.exp(-hi**2 / s2**2)
            de_dc0 = -norm * (ghi - glo)
            de_ds = -norm / sigma_px * (hi * ghi - lo * glo)
            return e, de_dc0, de_ds

        ex, dex, dsx = axis(cols, x0)
        ey, dey, dsy = axis(rows, y0)
        psf = ey[:, :, None] * ex[:, None, :]  # (m, rows, cols)
        mu = n[:, None, None] * psf + b[:, None, None]
        jac = np.stack([
            n[:, None, None] * ey[:, :, None] * dex[:, None, :],  # x
            n[:, None, None] * dey[:, :, None] * ex[:, None, :],  # y
            psf,                                                   # photons
            np.ones_like(psf),                                     # background
            n[:, None, None] * (dsy[:, :, None] * ex[:, None, :]
                                + ey[:, :, None] * dsx[:, None, :]),  # σ
        ], axis=1)
        rn = var_e2[rows[:, :, None], cols[:, None, :]]
        wgt = 1.0 / np.maximum(mu + rn, 1e-12)
        fisher = np.einsum("mpij,mqij,mij->mpq", jac, jac, wgt)
        try:
            inv = np.linalg.inv(fisher)
            out[start:start + len(t)] = np.sqrt(inv[:, 0, 0]) * pixel_nm
        except np.linalg.LinAlgError:
            for i, f in enumerate(fisher):
                try:
                    out[start + i] = math.sqrt(np.linalg.inv(f)[0, 0]) * pixel_nm
                except np.linalg.LinAlgError:
                    pass
    return out


# --------------------------------------------------------------------------
# Picasso
# --------------------------------------------------------------------------


class PicassoRunner:
    """identify + fit with picasso.localize on an in-memory movie."""

    def __init__(self, movie: np.ndarray, cam: dict, pixel_nm: float, box: int):
        import picasso
        from picasso import lib, localize

        self.picasso, self.lib, self.localize = picasso, lib, localize
        self.version = picasso.__version__
        # localize.fit() accepts only Picasso movie objects; _InMemoryMovie is
        # the adapter picasso.localize.localize_frames() itself uses for an
        # in-memory stack (spots are cut exactly as from a file).
        self.movie = localize._InMemoryMovie(movie)
        self.n_frames, self.height, self.width = movie.shape
        self.box = box
        g = cam["gain"]
        # Picasso's sCMOS calibration (Huang et al. 2013 units): offset [ADU],
        # variance [ADU²] of the dark readout, gain [ADU/e⁻] per pixel. smlm's
        # correction is d = g·flat·(raw − offset) e⁻, so Picasso's per-pixel
        # gain is 1/(g·flat); Picasso turns the variance back into e⁻² with
        # var·(g·flat)², i.e. var_e2·flat², the same noise in corrected units.
        self.calibration = {
            "offset": cam["offset"].astype(np.float32),
            "variance": (cam["variance_e2"] / g**2).astype(np.float32),
            "gain": (1.0 / (g * cam["flat"])).astype(np.float32),
        }
        # camera_info: with the calibration, its offset and gain maps replace
        # Baseline and Sensitivity; "Gain" is the EM gain (1 = no EMCCD
        # excess noise). The scalar camera uses the medians instead.
        self.camera_info = {
            "Baseline": float(np.median(cam["offset"])),
            "Sensitivity": g,
            "Gain": 1,
            "Qe": 1,
            "Pixelsize": pixel_nm,
        }
        # The metadata lib.ensure_sanity needs (what Picasso does on saving).
        self.info = [{"Width": self.width, "Height": self.height,
                      "Frames": self.n_frames}]
        # Threads Picasso uses: identify = int(0.8 · cores) workers (the
        # default cpu_utilization of its settings), Gaussian fits are serial.
        self.identify_threads = lib.n_workers(0.8)

    def identify(self, min_ng: float, frames: int | None = None):
        """Picasso identify (threaded as in its GUI/CLI) on all frames or the
        first `frames`."""
        bounds = None if frames is None else (0, frames - 1)
        # Picasso prints notes (e.g. about its cpu_utilization setting) to
        # stdout; keep stdout for the report.
        with contextlib.redirect_stdout(sys.stderr):
            ids, _ = self.localize.identify(
                self.movie, min_ng, self.box, frame_bounds=bounds, threaded=True
            )
        return ids

    def fit(self, ids, method: str, scmos: bool):
        """Picasso fit of the identified spots; returns (raw locs, sanitized
        locs), the latter being what Picasso writes to its HDF5 file."""
        with contextlib.redirect_stdout(sys.stderr):
            locs, _ = self.localize.fit(
                self.movie,
                camera_info=dict(self.camera_info),
                identifications=ids,
                box=self.box,
                fitting_method=method,
                camera_calibration=self.calibration if scmos else None,
                multiprocess=True,
            )
        return locs, self.lib.ensure_sanity(locs, self.info)


def picasso_nm(locs, pixel_nm):
    """Picasso locs → (1-based frame, x_nm, y_nm)."""
    return (locs["frame"].to_numpy().astype(np.int64) + 1,
            (locs["x"].to_numpy(np.float64) + 0.5) * pixel_nm,
            (locs["y"].to_numpy(np.float64) + 0.5) * pixel_nm)


def scan_min_ng(runner, truth, pixel_nm, frames, candidates):
    """Pick Picasso's minimum net gradient by the best F1 on the first frames.

    Identification is run once at the lowest candidate and the spots are
    fitted (gausslq, sCMOS calibration); a higher threshold keeps the subset
    with a larger net gradient (the local maxima do not depend on it), so
    every candidate is scored on exactly what identify would give."""
    ids = runner.identify(min(candidates), frames=frames)
    _, locs = runner.fit(ids, "gausslq", scmos=True)
    t = truth[truth["frame"] <= frames].reset_index(drop=True)
    dummy_crlb = np.full(len(t), np.nan)
    rows = []
    for ng in sorted(candidates):
        sel = locs[locs["net_gradient"] > ng]
        f, x, y = picasso_nm(sel, pixel_nm)
        s, _ = score(t, f, x, y, pixel_nm, dummy_crlb)
        rows.append({"min_ng": float(ng), "recall": s["recall"],
                     "precision": s["precision"], "f1": s["f1"]})
    best = max(rows, key=lambda r: r["f1"])
    return best["min_ng"], rows


# --------------------------------------------------------------------------
# smlm
# --------------------------------------------------------------------------


def run_smlm(smlm: Path, sim: Path, out_csv: Path, pixel_nm, threads, estimator):
    """One `smlm localize` run: wall-clock seconds, peak RSS (MiB, from
    /usr/bin/time -v when available, else RUSAGE_CHILDREN, which is a max
    over all children so far) and the summary line smlm prints."""
    cmd = [str(smlm), "localize", str(sim / "movie.tif"),
           "--camera", str(sim / "camera"), "--pixel-size", str(pixel_nm),
           "--out", str(out_csv), "--threads", str(threads),
           "--estimator", estimator]
    gnu_time = Path("/usr/bin/time")
    use_time = gnu_time.exists()
    full = [str(gnu_time), "-v"] + cmd if use_time else cmd
    t0 = time.perf_counter()
    p = subprocess.run(full, capture_output=True, text=True)
    wall = time.perf_counter() - t0
    if p.returncode != 0:
        sys.exit(f"error: {' '.join(cmd)} failed ({p.returncode}):\n{p.stderr}")
    rss_mib = None
    if use_time:
        m = re.search(r"Maximum resident set size \(kbytes\): (\d+)", p.stderr)
        rss_mib = int(m.group(1)) / 1024 if m else None
    if rss_mib is None:  # Linux reports ru_maxrss in KiB
        rss_mib = resource.getrusage(resource.RUSAGE_CHILDREN).ru_maxrss / 1024
    summary = next((ln.strip() for ln in p.stderr.splitlines()
                    if ln.strip().startswith("localized")), "")
    return wall, rss_mib, summary


def read_smlm_csv(path: Path) -> pd.DataFrame:
    """smlm's table; `status` 0/1 are trusted fits (tables of releases
    before it had `converged` 0/1 instead)."""
    head = pd.read_csv(path, nrows=0).columns
    flag = "status" if "status" in head else "converged"
    df = pd.read_csv(path, usecols=["frame", "x [nm]", "y [nm]", flag, "crlb_x [nm]"])
    df["trusted"] = df[flag] <= 1 if flag == "status" else df[flag] == 1
    return df


# --------------------------------------------------------------------------
# Report
# --------------------------------------------------------------------------


def fmt(v, spec):
    if v is None or (isinstance(v, float) and not math.isfinite(v)):
        return "–"
    return format(v, spec)


def markdown_table(rows) -> str:
    head = ["method", "threads", "locs", "loc/s e2e", "frames/s e2e",
            "identify s", "fit s", "e2e s", "recall", "precision",
            "RMSE x nm", "RMSE y nm", "bias x/y nm", "CRLB x nm",
            "RMSE/CRLB", "RMSE/CRLB rep."]
    lines = ["| " + " | ".join(head) + " |",
             "|" + "|".join("---" for _ in head) + "|"]
    for r in rows:
        s = r["score"]
        lines.append("| " + " | ".join([
            r["method"], str(r["threads"]), str(s["n_locs"]),
            fmt(r["locs_per_s"], ",.0f"), fmt(r["frames_per_s"], ".1f"),
            fmt(r.get("identify_s"), ".3f"), fmt(r.get("fit_s"), ".3f"),
            fmt(r["e2e_s"], ".3f"), fmt(s["recall"], ".4f"),
            fmt(s["precision"], ".4f"), fmt(s["rmse_x_nm"], ".2f"),
            fmt(s["rmse_y_nm"], ".2f"),
            f"{fmt(s['bias_x_nm'], '+.2f')} / {fmt(s['bias_y_nm'], '+.2f')}",
            fmt(s["crlb_x_truth_nm"], ".2f"),
            fmt(s["rmse_over_crlb_truth"], ".3f"),
            fmt(s.get("rmse_over_crlb_reported"), ".3f"),
        ]) + " |")
    return "\n".join(lines)


def ratio_lines(rows) -> list[str]:
    """Speed (end-to-end time, i.e. frames/s) and accuracy ratios of the
    pairs that compare like with like."""
    by = {r["method"]: r for r in rows}
    pairs = [("smlm WLS", "Picasso LQ sCMOS"), ("smlm MLE", "Picasso MLE sCMOS"),
             ("smlm WLS", "Picasso MLE sCMOS"),
             ("smlm WLS 1 thread", "Picasso LQ sCMOS"),
             ("smlm MLE 1 thread", "Picasso MLE sCMOS")]
    out = []
    for a, b in pairs:
        if a not in by or b not in by:
            continue
        ra, rb = by[a], by[b]
        speed = rb["e2e_s"] / ra["e2e_s"]
        locs = ra["locs_per_s"] / rb["locs_per_s"]
        rmse = rb["score"]["rmse_x_nm"] / ra["score"]["rmse_x_nm"]
        out.append(
            f"{a} / {b} end-to-end: {speed:.2f}× (frames/s; loc/s {locs:.2f}×); "
            f"RMSE x {b} / {a}: {rmse:.3f}; recall {ra['score']['recall']:.4f} vs "
            f"{rb['score']['recall']:.4f}, precision {ra['score']['precision']:.4f} "
            f"vs {rb['score']['precision']:.4f}"
        )
    return out


# --------------------------------------------------------------------------
# Main
# --------------------------------------------------------------------------


def parse_args():
    ap = argparse.ArgumentParser(description=__doc__.split("\n\n")[0])
    ap.add_argument("--sim", required=True, type=Path,
                    help="directory written by `smlm simulate`")
    ap.add_argument("--smlm", type=Path, default=None,
                    help="smlm binary (default: target/release/smlm of this repository)")
    ap.add_argument("--threads", type=int, default=2, help="smlm worker threads")
    ap.add_argument("--pixel-size", type=float, default=70.0, help="nm")
    ap.add_argument("--repeats", type=int, default=3, help="timed runs; best is kept")
    ap.add_argument("--min-ng", type=float, default=None,
                    help="Picasso minimum net gradient (ADU); default: best F1 scan")
    ap.add_argument("--box", type=int, default=7, help="Picasso box size (px, odd)")
    ap.add_argument("--scan-frames", type=int, default=50,
                    help="frames used for the min-net-gradient scan")
    ap.add_argument("--no-scalar", action="store_true",
                    help="skip Picasso with the scalar (median) camera")
    ap.add_argument("--no-single-thread", action="store_true",
                    help="skip the extra 1-thread smlm runs")
    return ap.parse_args()


def main():
    args = parse_args()
    sim = args.sim.resolve()
    p_nm = args.pixel_size
    for f in ("movie.tif", "truth.csv", "camera/camera.toml"):
        if not (sim / f).exists():
            sys.exit(f"error: {sim / f} not found (make DIR with `smlm simulate`)")
    if args.box % 2 != 1 or args.box < 3:
        sys.exit("error: --box must be an odd number ≥ 3")

    # The binary is copied so that a rebuild by someone else during the run
    # cannot change what is being measured.
    smlm_src = (args.smlm or BENCH_DIR.parent / "target/release/smlm").resolve()
    if not smlm_src.exists():
        sys.exit(f"error: {smlm_src} not found; build it with `cargo build --release`")
    smlm = WORK_DIR / "smlm-under-test"
    shutil.copy2(smlm_src, smlm)
    smlm_sha = hashlib.sha256(smlm.read_bytes()).hexdigest()[:16]
    smlm_version = subprocess.run([str(smlm), "--version"], capture_output=True,
                                  text=True).stdout.strip()
    load_start = os.getloadavg()

    # ---- inputs ----------------------------------------------------------
    truth = read_truth(sim / "truth.csv")
    t0 = time.perf_counter()
    movie = tifffile.imread(sim / "movie.tif")  # warms the page cache too
    t0 = time.perf_counter()
    movie = tifffile.imread(sim / "movie.tif")  # timed read, warm cache
    load_s = time.perf_counter() - t0
    if movie.ndim == 2:
        movie = movie[None]
    n_frames, height, width = movie.shape
    cam = read_camera(sim / "camera", (height, width))
    log(f"movie {n_frames}×{height}×{width} {movie.dtype}, {len(truth)} true "
        f"emitters, gain {cam['gain']} e⁻/ADU; tifffile read {load_s:.3f} s")
    sigma_px = SMLM_PSF_FWHM_NM / (2 * math.sqrt(2 * math.log(2))) / p_nm
    truth_crlb = crlb_of_truth(truth, cam["variance_e2"], p_nm, sigma_px)

    rows = []

    # ---- Picasso ---------------------------------------------------------
    runner = PicassoRunner(movie, cam, p_nm, args.box)
    log(f"Picasso {runner.version}: identify uses {runner.identify_threads} "
        "thread(s), Gaussian fitting is serial")
    variants = [("LQ sCMOS", "gausslq", True), ("MLE sCMOS", "gaussmle", True)]
    if not args.no_scalar:
        variants += [("LQ scalar", "gausslq", False), ("MLE scalar", "gaussmle", False)]

    # Warm-up: compile numba kernels (identify's are not cached on disk) on a
    # few frames, for every fit variant. Not timed.
    t0 = time.perf_counter()
    warm_ids = runner.identify(args.min_ng or 100.0, frames=min(5, n_frames))
    for _, method, scmos in variants:
        runner.fit(warm_ids, method, scmos)
    jit_s = time.perf_counter() - t0
    log(f"Picasso warm-up (numba JIT, excluded from timings): {jit_s:.1f} s")

    scan = None
    if args.min_ng is None:
        # Candidates around Picasso's usual 1000 ADU at 2.2 ADU/e⁻, scaled to
        # this camera's ADU per e⁻ (the net gradient is in ADU).
        base = 1000.0 * (1.0 / cam["gain"]) / 2.2
        cands = [base * 2 ** (k / 2) for k in range(-6, 5)]  # base/8 … base·4
        frames = min(args.scan_frames, n_frames)
        min_ng, scan = scan_min_ng(runner, truth, p_nm, frames, cands)
        log(f"min net gradient scan on the first {frames} frames (LQ sCMOS):")
        for r in scan:
            log(f"  {r['min_ng']:8.1f}  recall {r['recall']:.4f}  precision "
                f"{r['precision']:.4f}  F1 {r['f1']:.4f}")
        if min_ng in (min(cands), max(cands)):
            log("  warning: the best value is at the edge of the scanned range")
        ng_source = f"best F1 of a scan on the first {frames} frames"
    else:
        min_ng, ng_source = args.min_ng, "--min-ng"
    log(f"Picasso min net gradient: {min_ng:.1f} ADU ({ng_source}); box {args.box}")

    # ---- timed runs: Picasso and smlm interleaved ----------------------
    # Each repeat runs Picasso (identify once, then every fit variant) and
    # then every smlm configuration, so both tools sample the same machine
    # load; the best of the repeats is kept for each.
    runs = [("smlm WLS", "wls", args.threads), ("smlm MLE", "mle", args.threads)]
    if args.threads != 1 and not args.no_single_thread:
        runs += [("smlm WLS 1 thread", "wls", 1), ("smlm MLE 1 thread", "mle", 1)]
    t_id = []
    t_fit = {v[0]: [] for v in variants}
    e2e = {v[0]: [] for v in variants}
    results = {}
    smlm_walls = {r[0]: [] for r in runs}
    smlm_rss = {r[0]: [] for r in runs}
    smlm_summary = {}
    for rep in range(args.repeats):
        t0 = time.perf_counter()
        ids = runner.identify(min_ng)
        ti = time.perf_counter() - t0
        t_id.append(ti)
        for name, method, scmos in variants:
            t0 = time.perf_counter()
            raw, sane = runner.fit(ids, method, scmos)
            tf = time.perf_counter() - t0
            t_fit[name].append(tf)
            e2e[name].append(load_s + ti + tf)
            results[name] = (raw, sane)
        log(f"repeat {rep + 1}/{args.repeats}: Picasso identify {ti:.3f} s, {len(ids)} "
            "spots; fit " + ", ".join(f"{n} {t_fit[n][-1]:.3f} s" for n in t_fit))
        for name, est, threads in runs:
            out_csv = sim / f"smlm_{est}_t{threads}.csv"
            w, r, smlm_summary[name] = run_smlm(smlm, sim, out_csv, p_nm, threads, est)
            smlm_walls[name].append(w)
            smlm_rss[name].append(r)
        log(f"repeat {rep + 1}/{args.repeats}: " + ", ".join(
            f"{n} {smlm_walls[n][-1]:.3f} s" for n in smlm_walls))
    picasso_rss = resource.getrusage(resource.RUSAGE_SELF).ru_maxrss / 1024

    # ---- scoring -----------------------------------------------------------
    for name, method, scmos in variants:
        raw, sane = results[name]
        f, x, y = picasso_nm(sane, p_nm)
        # gaussmle's lpx is the CRLB at the fitted parameters; gausslq's is
        # Mortensen's formula, not a CRLB, so it is not used as one.
        own = (sane["lpx"].to_numpy(np.float64) * p_nm) if method == "gaussmle" else None
        s, _ = score(truth, f, x, y, p_nm, truth_crlb, own)
        best = min(e2e[name])
        rows.append({
            "method": f"Picasso {name}", "tool": "picasso", "fitting_method": method,
            "camera": "sCMOS calibration" if scmos else "scalar (median offset, gain)",
            "threads": f"{runner.identify_threads}+1",
            "load_s": load_s, "identify_s": min(t_id), "fit_s": min(t_fit[name]),
            "e2e_s": best, "e2e_all_s": e2e[name],
            "locs_per_s": len(raw) / best, "frames_per_s": n_frames / best,
            "n_fitted": len(raw), "n_dropped_by_ensure_sanity": len(raw) - len(sane),
            "score": s,
        })
    for name, est, threads in runs:
        log(f"{name}: {smlm_summary[name]}")
        out_csv = sim / f"smlm_{est}_t{threads}.csv"
        locs = read_smlm_csv(out_csv)
        s, _ = score(truth, locs["frame"], locs["x [nm]"], locs["y [nm]"], p_nm,
                     truth_crlb, locs["crlb_x [nm]"])
        best = min(smlm_walls[name])
        rows.append({
            "method": name, "tool": "smlm", "estimator": est, "threads": threads,
            "e2e_s": best, "e2e_all_s": smlm_walls[name], "identify_s": None,
            "fit_s": None, "locs_per_s": len(locs) / best,
            "frames_per_s": n_frames / best,
            "n_not_converged": int((~locs["trusted"]).sum()),
            "peak_rss_mib": max(smlm_rss[name]), "summary": smlm_summary[name],
            "csv": str(out_csv), "score": s,
        })

    # ---- report ----------------------------------------------------------
    load_end = os.getloadavg()
    ratios = ratio_lines(rows)
    pic = [r for r in rows if r["tool"] == "picasso"]
    sm = [r for r in rows if r["tool"] == "smlm"]
    notes = [
        f"movie: {sim / 'movie.tif'} ({n_frames} frames, {width}×{height} px, "
        f"{len(truth)} true emitters); pixel {p_nm:g} nm; match radius 1 px "
        f"({p_nm:g} nm), one-to-one, nearest first, per frame",
        f"Picasso {runner.version}: min net gradient {min_ng:.1f} ADU ({ng_source}), "
        f"box {args.box}; threads 'a+b' = identify workers + fit threads; e2e = "
        f"tifffile read ({load_s:.3f} s) + identify + fit, numba JIT warm-up "
        f"({jit_s:.1f} s) excluded; scored on the rows lib.ensure_sanity keeps "
        "(what Picasso saves): dropped "
        + ", ".join(f"{r['method'][8:]} {r['n_dropped_by_ensure_sanity']}" for r in pic)
        + f" of the fitted spots; process peak RSS {picasso_rss:.0f} MiB",
        f"smlm {smlm_version} (sha256 {smlm_sha}): e2e = wall clock of `smlm "
        "localize` (process start, TIFF read, detect, fit, CSV write); peak RSS "
        + ", ".join(f"{r['method'][5:]} {r['peak_rss_mib']:.0f} MiB" for r in sm)
        + "; untrusted rows in the table (scored; 0 unless --keep-failed) "
        + ", ".join(f"{r['method'][5:]} {r['n_not_converged']}" for r in sm),
        "CRLB x nm: sqrt(mean CRLB_x²) of each method's own matched truths, "
        "pixel-integrated Gaussian at the true parameters, x/y/N/b/σ free, "
        f"{2 * CRLB_ROI_HALF + 1}×{2 * CRLB_ROI_HALF + 1} px, Poisson + per-pixel "
        "read noise; RMSE/CRLB = RMSE x / that. RMSE/CRLB rep. = RMSE x / sqrt(mean "
        "reported CRLB²) of the matched locs (smlm crlb_x; Picasso MLE lpx)",
        f"best of {args.repeats}; load average {load_start[0]:.2f} at start, "
        f"{load_end[0]:.2f} at end on {os.cpu_count()} cores (timings are lower "
        "bounds on a busy machine)",
    ]
    table = markdown_table(rows)
    print(table)
    print()
    for ln in ratios:
        print(ln)
    print()
    for ln in notes:
        print(f"- {ln}")

    report = {
        "sim": str(sim), "frames": n_frames, "width": width, "height": height,
        "n_truth": len(truth), "pixel_size_nm": p_nm, "repeats": args.repeats,
        "picasso": {"version": runner.version, "min_ng": min_ng,
                    "min_ng_source": ng_source, "min_ng_scan": scan, "box": args.box,
                    "identify_threads": runner.identify_threads, "fit_threads": 1,
                    "jit_warmup_s": jit_s, "load_s": load_s,
                    "peak_rss_mib": picasso_rss},
        "smlm": {"binary": str(smlm_src), "sha256_16": smlm_sha,
                 "version": smlm_version, "threads": args.threads},
        "machine": {"cores": os.cpu_count(), "platform": platform.platform(),
                    "python": platform.python_version(),
                    "loadavg_start": load_start, "loadavg_end": load_end},
        "rows": rows, "ratios": ratios, "notes": notes, "table_markdown": table,
    }
    (sim / "compare.json").write_text(json.dumps(report, indent=2, default=float))
    log(f"wrote {sim / 'compare.json'}")


if __name__ == "__main__":
    main()
