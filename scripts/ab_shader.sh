#!/usr/bin/env bash
# A/B of one shader file: times the benchmark with another version of the shader (A: a file, or `git show
# REV:PATH`) and the tree's (B), alternately, twice, one source at a time (a shader is read when a method is made).
# How the A/B figures in reports/benchmarks/NOTES.md were made, on llvmpipe and on the device machine.
# Usage: scripts/ab_shader.sh FILE_OR_REV SHADER_PATH OUT_PREFIX BENCHMARK_ARGS...
#   e.g. scripts/ab_shader.sh HEAD caustics/methods/shaders/two_pass_fused_scatter.comp.glsl /tmp/ab/masked \
#        --methods two-pass-fused --resolutions 512 --radii 3,7,31 --budget-s 10 --no-bound
# Writes OUT_PREFIX-{a,b}-{1,2}.csv; the tree's shader is put back however the runs end.
set -uo pipefail
a_source="$1" shader="$2" prefix="$3"; shift 3
PY="${PYTHON:-python3}"
b_copy="$(mktemp)"; cp "$shader" "$b_copy"
trap 'cp "$b_copy" "$shader"; rm -f "$b_copy"' EXIT
if [ -f "$a_source" ]; then cp "$a_source" "$b_copy.a"
else git show "$a_source:$shader" > "$b_copy.a" || { echo "no $shader at $a_source" >&2; exit 2; }; fi
mkdir -p "$(dirname "$prefix")"
for round in 1 2; do
  for side in a b; do
    if [ "$side" = a ]; then cp "$b_copy.a" "$shader"; else cp "$b_copy" "$shader"; fi
    "$PY" -m experiments.benchmark "$@" --out "$prefix-$side-$round.csv" || echo "A/B: side $side round $round failed"
  done
done
rm -f "$b_copy.a"
