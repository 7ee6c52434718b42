#!/usr/bin/env bash
# The main job: installs what is missing, builds the rig in release mode and runs the demo on the
# simulated rig. Extra arguments go to `rig demo`.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck disable=SC1091
[ -f "$HOME/.cargo/env" ] && . "$HOME/.cargo/env"
cargo run --release --locked -p rig -- demo "$@"
