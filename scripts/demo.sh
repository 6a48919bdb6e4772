#!/usr/bin/env bash
# The bundled demo (run by `make demo` after the set-up): generate the synthetic bimanual dataset with
# ground truth, check the rig, detect contacts from the torque residuals of one episode and render the
# skeleton control image of a state. The full `ropa augment` run joins here when it lands.
set -euo pipefail
cd "$(dirname "$0")/.."
ROPA=${ROPA:-target/release/ropa}
OUT=${ROPA_DEMO_OUT:-out/demo}
# Mesa (software Vulkan) wants a private runtime directory; without one it prints a harmless error line
if [ -z "${XDG_RUNTIME_DIR:-}" ] || [ ! -d "${XDG_RUNTIME_DIR}" ]; then
  XDG_RUNTIME_DIR=$(mktemp -d)
  export XDG_RUNTIME_DIR
  trap 'rm -rf "$XDG_RUNTIME_DIR"' EXIT
fi
echo "== ropa demo-data --out $OUT"
"$ROPA" demo-data --out "$OUT"
echo "== ropa robot check --config $OUT/task.toml"
"$ROPA" robot check --config "$OUT/task.toml"
echo "== ropa contacts --config $OUT/task.toml --episode $OUT/episode_0000.mcap"
"$ROPA" contacts --config "$OUT/task.toml" --episode "$OUT/episode_0000.mcap"
echo "== ropa render-skeleton … --step 40 --overlay --out $OUT/skeleton_step40.png"
"$ROPA" render-skeleton --config "$OUT/task.toml" --episode "$OUT/episode_0000.mcap" --step 40 --overlay --out "$OUT/skeleton_step40.png"
echo "demo finished: dataset and ground truth in $OUT/, skeleton overlay in $OUT/skeleton_step40.png"
