#!/usr/bin/env python3
"""Two builds side by side on a fixed set of runs: every table byte for byte,
every run record line for line (its version, command line and times aside),
and the wall time of each run.

    python3 bench/golden.py run --smlm OLD/smlm --out /tmp/g_old
    python3 bench/golden.py run --smlm target/release/smlm --out /tmp/g_new
    python3 bench/golden.py compare /tmp/g_old /tmp/g_new

`run` simulates small seeded movies and localizes them the ways users do:
2-D MLE and WLS with sCMOS maps and without (`--uncorrected`), plane and
temporal background, astigmatic and spline 3-D, multi-emitter, split view,
a run stopped by SIGINT and resumed, `--follow` on the finished file,
HDF5 and Parquet tables (where the build has them), the Python and Dask
paths (with --python, a Python where `import smlm` works), and `validate
--quick`'s CSVs; then `smlm rerun` (and `smlm.rerun`) of every table from
its record, each of which must give that table byte for byte. Each run's directory is its own working directory, so the
records hold the same relative paths in both. ~2 minutes on 2 cores.
`compare` exits 1 on any difference and prints each, and the two builds'
times per run and in total (run each build twice, or alternately, when
the ratio matters: 2 shared cores scatter by several per cent).
"""

from __future__ import annotations

import argparse
import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

# Record keys whose values differ between two runs of one build.
VOLATILE = ("smlm:", "command:", "seconds:", "live_end_s_after_last_frame_seen:", "resumed_at_frame:")


def sh(smlm: str, cwd: Path, args: list[str], times: dict, name: str) -> None:
    t = time.perf_counter()
    p = subprocess.run([smlm, *args], cwd=cwd, capture_output=True, text=True)
    times[name] = times.get(name, 0.0) + time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"error: {name}: smlm {' '.join(args)}: {p.stderr.strip().splitlines()[-1:]}")


def frames_done(sidecar: Path) -> int:
    """Frames complete in a partial run's checkpoint (0: none yet)."""
    try:
        m = re.search(r"^frames_done = (\d+)", sidecar.read_text(), re.M)
    except OSError:
        return 0
    return int(m.group(1)) if m else 0


def stopped_then_resumed(smlm: str, cwd: Path, args: list[str], times: dict) -> None:
    """A run stopped by SIGINT once its first frames are checkpointed, then
    resumed with --resume (the table must be the uninterrupted run's)."""
    t = time.perf_counter()
    out = Path(args[args.index("--out") + 1])
    sidecar = cwd / out.with_suffix(".partial.toml")
    p = subprocess.Popen([smlm, *args], cwd=cwd, stdout=subprocess.DEVNULL, stderr=subprocess.PIPE)
    while p.poll() is None and not frames_done(sidecar):
        time.sleep(0.001)
    if p.poll() is None:
        p.send_signal(signal.SIGINT)
    p.wait()
    if p.returncode == 0:
        sys.exit("error: resume: the run ended before it was stopped (a longer movie is needed)")
    times["resume"] = time.perf_counter() - t
    sh(smlm, cwd, [*args, "--resume"], times, "resume")


def python_runs(py: str, smlm: str, cwd: Path, times: dict) -> None:
    """The Python package's localize, and its Dask path, on sim2d."""
    code = f"""
import smlm, smlm.dask, tifffile
import dask.array as da
smlm.localize("sim2d/movie.tif", camera="sim2d/camera", threads=2).write("py_localize.csv")
movie = da.from_array(tifffile.imread("sim2d/movie.tif"), chunks=(20, -1, -1))
df = smlm.dask.localize(movie, camera="sim2d/camera", pixel_size=100, compute=True, threads=2)
df.to_csv("py_dask.csv", index=False, float_format="%.17g")
"""
    t = time.perf_counter()
    env = dict(os.environ, SMLM_BIN=str(Path(smlm).resolve()))
    py = str(Path(py).absolute()) if os.sep in py else py
    p = subprocess.run([py, "-c", code], cwd=cwd, capture_output=True, text=True, env=env)
    times["python"] = time.perf_counter() - t
    if p.returncode != 0:
        sys.exit(f"error: the Python runs: {p.stderr.strip().splitlines()[-1:]}")


def reruns(smlm: str, py: str | None, d: Path, times: dict) -> None:
    """`smlm rerun` (and `smlm.rerun` with a Python) of every table's record
    into rerun/ (rerun_py/): each must give its table byte for byte."""
    tables = [p for p in sorted(d.iterdir()) if p.suffix in (".csv", ".hdf5", ".parquet")
              and p.with_suffix(".yaml").exists() and "\nrun:\n" in p.with_suffix(".yaml").read_text()]
    (d / "rerun").mkdir(exist_ok=True)
    bad = []
    for t in tables:
        sh(smlm, d, ["rerun", t.with_suffix(".yaml").name, "--out", f"rerun/{t.name}"], times, "rerun")
        if (d / "rerun" / t.name).read_bytes() != t.read_bytes():
            bad.append(f"rerun/{t.name}")
    if py:
        (d / "rerun_py").mkdir(exist_ok=True)
        code = "import smlm, sys\nfor n in sys.argv[1:]:\n    smlm.rerun(n.rsplit('.', 1)[0] + '.yaml', out='rerun_py/' + n)\n"
        env = dict(os.environ, SMLM_BIN=str(Path(smlm).resolve()))
        t0 = time.perf_counter()
        p = subprocess.run([str(Path(py).absolute()) if os.sep in py else py, "-c", code, *[t.name for t in tables]],
                           cwd=d, capture_output=True, text=True, env=env)
        times["rerun_python"] = time.perf_counter() - t0
        if p.returncode != 0:
            sys.exit(f"error: smlm.rerun: {p.stderr.strip().splitlines()[-1:]}")
        bad += [f"rerun_py/{t.name}" for t in tables if (d / "rerun_py" / t.name).read_bytes() != t.read_bytes()]
    if bad:
        sys.exit(f"error: rerun gave another table: {', '.join(bad)}")
    print(f"rerun: {len(tables)} tables reproduced byte for byte" + (" (CLI and Python)" if py else ""), file=sys.stderr)


def run(a: argparse.Namespace) -> None:
    smlm = str(Path(a.smlm).resolve())
    d = Path(a.out)
    d.mkdir(parents=True, exist_ok=True)
    times: dict[str, float] = {}
    s = lambda name, *args: sh(smlm, d, list(args), times, name)  # noqa: E731
    loc = lambda name, movie, *args: s(name, "localize", movie, "--threads", "2", *args)  # noqa: E731

    s("simulate", "simulate", "--out", "sim2d", "--size", "96x96", "--frames", "100", "--on-probability", "0.3",
      "--seed", "3")
    s("simulate", "simulate", "--out", "long", "--size", "128x128", "--frames", "2000", "--layout", "random",
      "--density", "1", "--on-probability", "0.5", "--seed", "7")
    s("simulate", "simulate", "--out", "dense", "--size", "96x96", "--frames", "30", "--layout", "random",
      "--density", "4", "--seed", "4")
    s("simulate", "simulate", "--out", "pupil", "--psf", "pupil", "--z-range", "-400:400", "--pixel-size", "100",
      "--frames", "40", "--size", "128x128", "--layout", "random", "--density", "8", "--photons", "2000",
      "--background", "10", "--beads", "12", "--bead-z-range", "-800:800", "--seed", "5")
    s("simulate", "simulate", "--out", "split", "--split", "left-right", "--size", "192x96", "--frames", "30",
      "--pixel-size", "100", "--psf-fwhm", "306", "--spacing", "10", "--margin", "7", "--photons", "1000:3000",
      "--background", "10", "--channel-shift", "3,-2", "--seed", "6")
    s("calibrate", "calibrate", "psf", "pupil/beads.tif", "--z-step", "20", "--pixel-size", "100",
      "--camera", "pupil/camera", "--out", "pupil/psf.toml")
    s("calibrate", "calibrate", "split", "split/beads.tif", "--split", "left-right", "--camera", "split/camera",
      "--pixel-size", "100", "--psf-fwhm", "306", "--out", "split/reg.toml")

    m2, c2 = "sim2d/movie.tif", ["--camera", "sim2d/camera"]
    loc("mle_maps", m2, *c2, "--out", "mle_maps.csv")
    loc("wls_maps", m2, *c2, "--estimator", "wls", "--out", "wls_maps.csv")
    loc("mle_uncorrected", m2, *c2, "--uncorrected", "--out", "mle_uncorrected.csv")
    loc("wls_uncorrected", m2, *c2, "--uncorrected", "--estimator", "wls", "--out", "wls_uncorrected.csv")
    loc("plane", m2, *c2, "--background", "plane", "--out", "plane.csv")
    loc("temporal", m2, *c2, "--background", "temporal", "--out", "temporal.csv")
    loc("given_width", m2, *c2, "--psf-fwhm", "250", "--keep-failed", "--out", "given_width.csv")
    loc("astig", "pupil/movie.tif", "--camera", "pupil/camera", "--pixel-size", "100", "--psf", "pupil/psf.toml",
        "--model", "astig", "--out", "astig.csv")
    loc("spline", "pupil/movie.tif", "--camera", "pupil/camera", "--pixel-size", "100", "--psf", "pupil/psf.toml",
        "--model", "spline", "--out", "spline.csv")
    loc("multi", "dense/movie.tif", "--camera", "dense/camera", "--multi-emitter", "--out", "multi.csv")
    loc("split", "split/movie.tif", "--camera", "split/camera", "--split", "left-right", "--registration",
        "split/reg.toml", "--dyes", "0.3,0.7", "--psf-fwhm", "306", "--out", "split.csv")
    loc("follow", m2, *c2, "--follow", "--idle", "0.3", "--out", "follow.csv")
    loc("hdf5", m2, *c2, "--out", "hdf5.hdf5")
    if a.parquet:
        loc("parquet", m2, *c2, "--out", "parquet.parquet")
    stopped_then_resumed(smlm, d, ["localize", "long/movie.tif", "--camera", "long/camera", "--threads", "2",
                                   "--out", "resume.csv"], times)
    s("validate", "validate", "--quick", "--threads", "2", "--out", "validate")
    if a.python:
        python_runs(a.python, smlm, d, times)
    if not a.no_rerun:
        reruns(smlm, a.python, d, times)
    (d / "times.json").write_text(json.dumps(times, indent=1))
    print(f"{len(times)} runs in {sum(times.values()):.1f} s; outputs in {d}", file=sys.stderr)


def outputs(d: Path) -> list[Path]:
    """The tables, records and CSVs a run directory holds (not its inputs)."""
    keep = []
    for p in sorted(d.rglob("*")):
        rel = p.relative_to(d)
        if not p.is_file() or rel.parts[0] in ("sim2d", "long", "dense", "pupil", "split", "rerun", "rerun_py") and p.suffix != ".toml":
            continue
        if rel.name == "times.json" or p.suffix in (".png",):
            continue
        if rel.parts[0] == "validate" and p.suffix != ".csv":
            continue  # index.md holds the run's times
        keep.append(rel)
    return keep


def record_lines(p: Path) -> list[str]:
    return [line for line in p.read_text().splitlines() if not line.lstrip().startswith(VOLATILE)]


def compare(a: argparse.Namespace) -> None:
    da, db = Path(a.a), Path(a.b)
    fa, fb = set(outputs(da)), set(outputs(db))
    bad = 0
    for rel in sorted(fa ^ fb):
        print(f"only in {'the first' if rel in fa else 'the second'}: {rel}")
        bad += 1
    for rel in sorted(fa & fb):
        pa, pb = da / rel, db / rel
        if rel.suffix == ".yaml" and rel.parts[0] != "validate":
            la, lb = record_lines(pa), record_lines(pb)
            if la != lb and la == lb[:len(la)]:
                keys = [x.split(":")[0] for x in lb[len(la):] if not x.startswith(" ")]
                print(f"record differs: {rel}: the second adds {', '.join(keys)} at its end")
                bad += 1
            elif la != lb:
                diff = [f"  - {x}\n  + {y}" for x, y in zip(la, lb) if x != y][:5]
                print(f"record differs: {rel}\n" + "\n".join(diff) + (
                    f"\n  ({len(la)} vs {len(lb)} lines)" if len(la) != len(lb) else ""))
                bad += 1
        elif pa.read_bytes() != pb.read_bytes():
            print(f"differs: {rel} ({pa.stat().st_size} vs {pb.stat().st_size} bytes)")
            bad += 1
    ta = json.loads((da / "times.json").read_text())
    tb = json.loads((db / "times.json").read_text())
    print("| run | first (s) | second (s) | second ÷ first |\n|---|---|---|---|")
    for k in ta:
        if k in tb:
            print(f"| {k} | {ta[k]:.2f} | {tb[k]:.2f} | {tb[k] / ta[k]:.3f} |")
    sa, sb = sum(ta.values()), sum(tb.values())
    print(f"| total | {sa:.2f} | {sb:.2f} | {sb / sa:.3f} |")
    n = len(fa & fb)
    print(f"{n - bad if bad <= n else 0} of {n} outputs identical" + (f"; {bad} differences" if bad else ""))
    sys.exit(1 if bad else 0)


def main() -> None:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    sub = ap.add_subparsers(dest="cmd", required=True)
    r = sub.add_parser("run", help="run the fixed set with one build")
    r.add_argument("--smlm", default="target/release/smlm")
    r.add_argument("--out", required=True)
    r.add_argument("--parquet", action="store_true", help="the build has the parquet feature")
    r.add_argument("--python", help="a Python where `import smlm` works (the Python and Dask runs)")
    r.add_argument("--no-rerun", action="store_true", help="skip `smlm rerun` of each table (a build without it)")
    c = sub.add_parser("compare", help="compare two run directories")
    c.add_argument("a")
    c.add_argument("b")
    a = ap.parse_args()
    run(a) if a.cmd == "run" else compare(a)


if __name__ == "__main__":
    main()
