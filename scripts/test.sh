#!/usr/bin/env bash
# The test suite: installs what is missing, then runs every test of the workspace (unit, property,
# CLI and cross-crate scenario tests). Extra arguments go to `cargo test`.
set -euo pipefail
cd "$(dirname "$0")/.."
./scripts/setup.sh
# shellcheck disable=SC1091
[ -f "$HOME/.cargo/env" ] && . "$HOME/.cargo/env"
cargo test --workspace --locked "$@"
