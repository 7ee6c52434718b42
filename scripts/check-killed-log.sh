#!/usr/bin/env bash
# A recorder killed with SIGKILL leaves a log that the stock MCAP readers open: records a mocap
# demo on the simulated rig, kills it mid-episode, and reads its log.mcap with the Python `mcap`
# package (tests/python/read_mcap_log.py) and the TypeScript `@mcap/core` reader that Foxglove
# uses (tests/js/read_mcap_log.mjs), then recovers the episode and prints what rig kept.
# Needs python3 with venv and node with npm; both readers are installed into target/ from the
# package registries. The suite's own test of this (rig/tests/app/recording_integrity.rs) runs the
# Python reader only.
#
#   scripts/check-killed-log.sh [SECONDS_BEFORE_KILL]   # default 3
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck disable=SC1091
[ -f "$HOME/.cargo/env" ] && . "$HOME/.cargo/env"
wait_s="${1:-3}"
cargo build -q --locked -p rig
rig=target/debug/rig
tools=target/mcap-readers
mkdir -p "$tools"
if [ ! -x "$tools/venv/bin/python" ]; then
    python3 -m venv "$tools/venv"
    "$tools/venv/bin/pip" install -q mcap
fi
if [ ! -d "$tools/node_modules/@mcap/core" ]; then
    npm install -s --prefix "$tools" @mcap/core@2 @mcap/support@1
fi
work=$(mktemp -d)
trap 'rm -rf "$work"' EXIT
"$rig" record mocap --sim --cameras 4 --seconds 30 --realtime --out "$work/eps" --name killed \
    >"$work/record.log" 2>&1 &
pid=$!
sleep "$wait_s"
kill -9 "$pid"
wait "$pid" 2>/dev/null || true
log="$work/eps/killed/log.mcap"
echo "killed after ${wait_s} s: $(stat -c %s "$log") bytes of log; last progress line:"
grep 'frame-set' "$work/record.log" | tail -1 || true
echo "python mcap:     $("$tools/venv/bin/python" tests/python/read_mcap_log.py "$log")"
cp tests/js/read_mcap_log.mjs "$tools/"
echo "@mcap/core:      $(node "$tools/read_mcap_log.mjs" "$log")"
"$rig" record mocap --sim --cameras 1 --seconds 0.1 --out "$work/eps" --name next \
    | grep -i 'recovered' || true
