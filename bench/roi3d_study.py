#!/usr/bin/env python3
"""The fit ROI of a calibrated 3-D PSF: `smlm localize --psf` at its default
half size and at each of --halves, scored against the truth (recall, x/y/z
RMSE) and timed against a 2-D run of the same movie (docs/calibrate-psf.md,
"The localization ROI of a 3-D PSF").

    target/release/smlm simulate --out pb --psf pupil --z-range -400:400 --pixel-size 100 \\
        --frames 1000 --size 256x256 --layout random --density 30 --photons 2000 \\
        --background 10 --beads 16 --bead-z-range -800:800
    target/release/smlm calibrate psf pb/beads.tif --z-step 20 --pixel-size 100 \\
        --camera pb/camera --out pb/psf.toml
    python3 bench/roi3d_study.py --sim pb

Matching: per frame, localizations and true emitters one to one, nearest
pairs first, within --radius nm laterally (default 200). loc/s is the best
of --repeats runs, each right after a 2-D run (the ratio is to that run).

A second table compares each model's default with every other half size
on the same emitters: recall's difference with its paired standard error
(√(found by one only) / emitters), and the x/y/z RMSE on the emitters both
runs found, whose difference's standard error is bootstrapped over frames
(--boot resamples). A half size that a run's RMSE differs from by 2 SE or
more is a real difference; less is the movie's noise. Needs numpy.
"""

from __future__ import annotations

import argparse
import csv
import re
import subprocess
import sys
import tempfile
from pathlib import Path

import numpy as np


def read_table(path: Path, cols: list[str]) -> np.ndarray:
    with open(path, newline="") as f:
        r = csv.reader(f)
        head = next(r)
        idx = [head.index(c) for c in cols]
        rows = [[float(row[i]) for i in idx] for row in r]
    return np.array(rows).reshape(-1, len(cols))


def match(truth: np.ndarray, locs: np.ndarray, radius: float) -> list[tuple[int, int]]:
    """One-to-one pairs (truth row, loc row) per frame, nearest first."""
    pairs = []
    for f in np.unique(truth[:, 0]):
        ti = np.flatnonzero(truth[:, 0] == f)
        li = np.flatnonzero(locs[:, 0] == f)
        if len(li) == 0:
            continue
        d = np.hypot(truth[ti, 1][:, None] - locs[li, 1][None, :], truth[ti, 2][:, None] - locs[li, 2][None, :])
        order = np.argsort(d, axis=None)
        used_t, used_l = set(), set()
        for k in order:
            a, b = divmod(int(k), len(li))
            if d[a, b] > radius:
                break
            if a in used_t or b in used_l:
                continue
            used_t.add(a)
            used_l.add(b)
            pairs.append((ti[a], li[b]))
    return pairs


def run(smlm: str, sim: Path, out: Path, extra: list[str]) -> float:
    """Runs localize; returns its loc/s from the summary line."""
    args = [smlm, "localize", str(sim / "movie.tif"), "--camera", str(sim / "camera"), "--pixel-size", "100",
            "--out", str(out), *extra]
    p = subprocess.run(args, capture_output=True, text=True)
    if p.returncode != 0:
        sys.exit(f"error: {' '.join(args)}: {p.stderr.strip()}")
    m = re.search(r"([0-9]+) loc/s", p.stderr + p.stdout)
    if not m:
        sys.exit(f"error: no loc/s in the summary of {' '.join(args)}")
    return float(m.group(1))


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("--sim", type=Path, required=True, help="a `smlm simulate` directory with psf.toml")
    ap.add_argument("--psf", type=Path, help="the calibration (default SIM/psf.toml)")
    ap.add_argument("--smlm", default="target/release/smlm")
    ap.add_argument("--halves", default="4,5,6,7,8,10,12", help="half sizes (px) to compare with the default")
    ap.add_argument("--radius", type=float, default=200.0, help="matching radius (nm)")
    ap.add_argument("--repeats", type=int, default=3)
    ap.add_argument("--boot", type=int, default=500, help="bootstrap resamples of the frames")
    a = ap.parse_args()
    psf = a.psf or a.sim / "psf.toml"
    truth = read_table(a.sim / "truth.csv", ["frame", "x [nm]", "y [nm]", "z [nm]"])
    print(f"{len(truth)} true emitters; matched within {a.radius:.0f} nm", file=sys.stderr)
    print("| model | half size | recall | RMSE x, y, z (nm) | loc/s ÷ 2-D run's |")
    print("|---|---|---|---|---|")
    found: dict = {}
    with tempfile.TemporaryDirectory() as tmp:
        tmp = Path(tmp)
        for model in ["astig", "spline"]:
            for half in ["default"] + a.halves.split(","):
                extra = ["--psf", str(psf), "--model", model]
                if half != "default":
                    extra += ["--roi-half-size", half]
                out = tmp / f"{model}_{half}.csv"
                ratios = []
                for _ in range(a.repeats):
                    two_d = run(a.smlm, a.sim, tmp / "2d.csv", ["--psf-fwhm", "auto"])
                    ratios.append(run(a.smlm, a.sim, out, extra) / two_d)
                locs = read_table(out, ["frame", "x [nm]", "y [nm]", "z [nm]"])
                pairs = match(truth, locs, a.radius)
                t = truth[[i for i, _ in pairs]]
                l = locs[[j for _, j in pairs]]
                rmse = np.sqrt(np.mean((l[:, 1:4] - t[:, 1:4]) ** 2, axis=0))
                if half == "default":
                    rec = (tmp / f"{model}_{half}.yaml").read_text()
                    m = re.search(r"roi_half_size_px: (\d+)", rec)
                    half = f"{m.group(1) if m else '?'} (default)"
                print(f"| {model} | {half} | {len(pairs) / len(truth):.4f} | "
                      f"{rmse[0]:.2f}, {rmse[1]:.2f}, {rmse[2]:.2f} | {max(ratios):.2f} |", flush=True)
                found[(model, half.split(" ")[0], half.endswith("(default)"))] = {
                    i: (l[k, 1:4] - t[k, 1:4]) for k, (i, _) in enumerate(pairs)}
    paired_table(truth, found, a.boot)


def paired_table(truth: np.ndarray, found: dict, boot: int) -> None:
    """Each model's default against its other half sizes on the same emitters."""
    rng = np.random.default_rng(1)
    frames = truth[:, 0].astype(int)
    nf = frames.max() + 1
    print("\n| model | default vs half size | recall, default − other (SE) | RMSE x, y, z on both runs' emitters, default − other, nm (SE) |")
    print("|---|---|---|---|")
    for (model, dh, is_def), a in found.items():
        if not is_def:
            continue
        for (m2, h2, d2), b in found.items():
            if m2 != model or d2:
                continue
            only_a, only_b = len(a.keys() - b.keys()), len(b.keys() - a.keys())
            d_rec = (only_a - only_b) / len(truth)
            se_rec = np.sqrt(only_a + only_b) / len(truth)
            both = np.array(sorted(a.keys() & b.keys()))
            ea = np.array([a[i] for i in both]) ** 2
            eb = np.array([b[i] for i in both]) ** 2
            fr = frames[both]
            # Per-frame sums, so that a resample of frames is a weighted sum.
            sa = np.zeros((nf, 3))
            sb = np.zeros((nf, 3))
            cnt = np.bincount(fr, minlength=nf).astype(float)
            for k in range(3):
                sa[:, k] = np.bincount(fr, ea[:, k], minlength=nf)
                sb[:, k] = np.bincount(fr, eb[:, k], minlength=nf)
            diff = np.sqrt(sa.sum(0) / cnt.sum()) - np.sqrt(sb.sum(0) / cnt.sum())
            w = rng.multinomial(nf, np.full(nf, 1.0 / nf), size=boot).astype(float)
            n = w @ cnt
            reps = np.sqrt((w @ sa) / n[:, None]) - np.sqrt((w @ sb) / n[:, None])
            se = reps.std(axis=0, ddof=1)
            cells = ", ".join(f"{d:+.2f} ({e:.2f})" for d, e in zip(diff, se))
            print(f"| {model} | {dh} vs {h2} | {d_rec:+.4f} ({se_rec:.4f}) | {cells} |", flush=True)


if __name__ == "__main__":
    main()
