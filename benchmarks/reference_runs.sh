#!/usr/bin/env bash
# The redesign's "changes no number" check: the same fixed runs with two code trees, then
# `python benchmarks/compare_runs.py BEFORE AFTER`.
#   usage: benchmarks/reference_runs.sh SRC_DIR OUT_DIR      (SRC_DIR: a tree's src/)
# Threads pinned to 1 so that the bits do not depend on the machine's BLAS threading.
set -euo pipefail
SRC=$(cd "$1" && pwd); OUT=$2
PY=${PYTHON:-$(pwd)/.venv/bin/python}
export PYTHONPATH=$SRC OMP_NUM_THREADS=1 OPENBLAS_NUM_THREADS=1 MKL_NUM_THREADS=1
RS="$PY -m radioshear"
mkdir -p "$OUT"; cd "$OUT"
T0=$(date +%s)
$RS simulate --n 200 --seed 31337 --out d200 --workers 2 --shard-size 25 --no-progress
$RS bench --data d200 --methods moments,supercals,lensfit,deepshape --out bench --workers 2 \
    --no-progress > bench.log
$RS shear --method moments --fields 4 --per-field 16 --protocol paired-noise \
    --out shear-moments --bootstrap 50 --no-progress > shear-moments.log
$RS shear --method lensfit --fields 2 --per-field 4 --protocol paired-noise \
    --out shear-lensfit --bootstrap 50 --no-progress > shear-lensfit.log
$RS shear --method deepshape --fields 1 --per-field 8 --protocol paired-noise \
    --out shear-deepshape --bootstrap 50 --no-progress --method-options '{"rotations": 1}' \
    > shear-deepshape.log
echo "reference runs: $(( $(date +%s) - T0 )) s"
