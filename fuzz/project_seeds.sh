#!/usr/bin/env bash
# Seeds made by smlm itself, added to fuzz/corpus/: a tiny simulated movie
# (uint16, with its ImageJ header and record), its camera directory (as the
# camera target's input: camera.toml, 0, flags, offset.tif), the table
# `localize` writes from it as CSV, Picasso HDF5 and Parquet, and the
# astigmatic psf.toml `simulate` writes.
#
#   fuzz/project_seeds.sh [SMLM_BINARY]   (default: target/release/smlm, built with --features parquet)
set -euo pipefail
cd "$(dirname "$0")/.."
smlm="${1:-target/release/smlm}"
tmp=$(mktemp -d)
trap 'rm -rf "$tmp"' EXIT
c=fuzz/corpus
mkdir -p $c/tiff $c/camera $c/table_csv $c/table_hdf5 $c/table_parquet $c/psf_file

"$smlm" simulate --out "$tmp/sim" --size 16x12 --frames 3 --psf astigmatic --spacing 8 --margin 4 --seed 1 >/dev/null
cp "$tmp/sim/movie.tif" $c/tiff/project_movie
cp "$tmp/sim/psf.toml" $c/psf_file/project_psf
cp "$tmp/sim/truth.csv" $c/table_csv/project_truth
{ cat "$tmp/sim/camera/camera.toml"; printf '\0\003'; cat "$tmp/sim/camera/offset.tif"; } >$c/camera/project_maps
cp "$tmp/sim/camera/camera.toml" $c/camera/project_toml

for ext in csv hdf5 parquet; do
    "$smlm" localize "$tmp/sim/movie.tif" --camera "$tmp/sim/camera" --out "$tmp/locs.$ext" >/dev/null 2>&1
done
cp "$tmp/locs.csv" $c/table_csv/project_locs
cp "$tmp/locs.hdf5" $c/table_hdf5/project_locs
cp "$tmp/locs.parquet" $c/table_parquet/project_locs
# and cut short
head -c 600 "$tmp/locs.hdf5" >$c/table_hdf5/project_truncated
head -c 4000 "$tmp/locs.parquet" >$c/table_parquet/project_truncated
