#!/usr/bin/env bash
# Long fuzzing runs of every decoder and file parser (issue 22), on the stable toolchain.
#
# The fuzz targets are proptest properties over arbitrary bytes and over valid encodings mutated
# (truncated, bytes flipped, inserted or removed, length fields set to extremes):
#   drivers/tests/fuzz.rs    the xArm codec and report stream, MVN datagrams and the reassembler,
#                            Allegro CAN frames, the trigger box's lines (the pendant's datagrams
#                            are fuzzed beside their decoder, drivers/src/deadman.rs)
#   rig/tests/app/fuzz_files.rs  R trajectory files, the rig file and its robot sections,
#                            episode.json, the episode log (cut at every offset, mutated); inputs
#                            that could abort the process run in a child process
# `scripts/test.sh` (CI) runs them with 24 to 1024 cases each, under half a minute on two cores.
# This script runs them with FUZZ_CASES cases per property (default 100000), in the dev
# profile (our crates at opt-level 1, dependencies at 2), and nothing else; properties whose cases
# cost milliseconds (files, child processes) run a fraction of that (`config_scaled` in the
# files). A failure prints the minimal input; keep it as a named regression test in the fuzz
# file (no proptest-regressions files are written).
#
#   scripts/fuzz.sh                    # 100000 cases per property, both files
#   scripts/fuzz.sh --cases 20000      # fewer
#   scripts/fuzz.sh --cases 5000 mvn   # only the properties whose name contains "mvn"
set -euo pipefail
cd "$(dirname "$0")/.."
# shellcheck disable=SC1091
[ -f "$HOME/.cargo/env" ] && . "$HOME/.cargo/env"

cases="${FUZZ_CASES:-100000}"
if [ "${1:-}" = "--cases" ]; then
    cases="${2:?--cases needs a number}"
    shift 2
fi
case "$cases" in
    '' | *[!0-9]*) echo "fuzz.sh: --cases must be a positive integer, got '$cases'" >&2; exit 2 ;;
esac
filter=("$@")

# FUZZ_CASES, not proptest's PROPTEST_CASES (which would override every property's count alike,
# the slow ones' smaller share included).
export FUZZ_CASES="$cases"
unset PROPTEST_CASES
# Shrinking a failure found deep in a long run can take long: bound it.
export PROPTEST_MAX_SHRINK_ITERS="${PROPTEST_MAX_SHRINK_ITERS:-4096}"
echo "fuzzing with $FUZZ_CASES cases per property"
start=$(date +%s)
cargo test --locked -p drivers --test fuzz -- "${filter[@]}"
# The file parsers' properties are the `fuzz_files` module of rig's one test binary; a filter
# given here may also pick other tests of that binary whose names contain it.
if ((${#filter[@]})); then rig_filter=("${filter[@]}"); else rig_filter=(fuzz_files::); fi
cargo test --locked -p rig --test app -- "${rig_filter[@]}"
echo "fuzzing done in $(( $(date +%s) - start )) s"
