#!/usr/bin/env bash
# The bundled demo (run by `make demo` after the set-up): generate the synthetic bimanual dataset with
# ground truth, augment it with `ropa augment` and the small models shipped in assets/models/ (trained by
# ropa on other demo-data episodes; README "The demo models"), and measure the result against the truth.
set -euo pipefail
cd "$(dirname "$0")/.."
ROPA=${ROPA:-target/release/ropa}
DATA=out/demo              # configs/demo.toml reads the dataset from here
OUT=out/demo-augmented
# Mesa (software Vulkan) wants a private runtime directory; without one it prints a harmless error line
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
  trap 'rm -rf "$XDG_RUNTIME_DIR"' EXIT
fi
# torch uses every core unless OMP_NUM_THREADS says otherwise: on this project's 2-core machine the demo's
# augment took 59.5 s with two torch threads and 81.6 s with one (same figures from ropa eval); set
# OMP_NUM_THREADS=1 when other jobs share the cores, where OpenMP threads spin against them
echo "== ropa demo-data --out $DATA"
"$ROPA" demo-data --out "$DATA"
# the demo's own output of an earlier run (never a user's directory: only one holding ropa's manifest)
if [ -e "$OUT" ]; then
  if [ -f "$OUT/manifest.json" ]; then rm -rf "$OUT"; else echo "$OUT exists and is not a ropa output: move it away" >&2; exit 1; fi
fi
echo "== ropa augment --config configs/demo.toml --out $OUT"
"$ROPA" augment --config configs/demo.toml --out "$OUT"
echo "== ropa eval --config configs/demo.toml --augmented $OUT"
"$ROPA" eval --config configs/demo.toml --augmented "$OUT"
echo
echo "demo finished:"
echo "  augmented dataset: $OUT/augmented/*.mcap (originals in $OUT/original/, provenance in $OUT/provenance/)"
echo "  manifest:          $OUT/manifest.json"
echo "  report:            $OUT/report/index.html (contact sheet: $OUT/report/contact_sheet.png)"
