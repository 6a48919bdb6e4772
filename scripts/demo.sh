#!/usr/bin/env bash
# The bundled demo (run by `make demo` after the set-up). For now: load the demo rig (two UR5 + 2F-85
# arms) from configs/demo.toml, print both TCP poses and check an IK round trip per arm.
set -euo pipefail
cd "$(dirname "$0")/.."
ROPA=${ROPA:-target/release/ropa}
echo "== ropa robot check --config configs/demo.toml"
"$ROPA" robot check --config configs/demo.toml | python3 -m json.tool
echo "demo finished: the rig loads and both arms pass the FK -> IK -> FK round trip"
