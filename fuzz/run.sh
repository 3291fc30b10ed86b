#!/usr/bin/env bash
# Builds navstack's fuzz targets and runs each one, bounded, with one job, from its committed seeds.
#
#   bash fuzz/run.sh [SECONDS_PER_TARGET | --runs N] [TARGET...]
#
# SECONDS_PER_TARGET (default 60) bounds each target by time (-max_total_time), --runs N by inputs
# (-runs). TARGETs default to all of them (TARGETS below). Exit status: 0 when no target found anything,
# 1 when one crashed (panic, abort, out of memory, timeout: the reproducer is under
# fuzz/artifacts/<target>/), 2 on a usage or build error, 3 when nightly Rust or cargo-fuzz is missing
# (CI then relies on the stable fallback, `cargo test --release --test fuzz_inputs`).
#
# Environment: FUZZ_SANITIZER (default none; address for ASan, slower), FUZZ_TARGET_DIR (default
# fuzz/target), FUZZ_RSS_LIMIT_MB (default 2048), FUZZ_TIMEOUT_S (per input, default 10),
# FUZZ_INSTALL=1 (install cargo-fuzz with `cargo install cargo-fuzz --locked` if it is missing).
set -uo pipefail

SCRIPT="$(cd "$(dirname "$0")" && pwd)/$(basename "$0")"
cd "$(dirname "$SCRIPT")"
FUZZ_DIR=$(pwd)

TARGETS=(
  codec_transmit codec_reception codec_modem_link
  codec_dead_reckoning codec_nav_fix codec_beacon_command codec_truth
  codec_estimate codec_planner_state codec_planned_path
  codec_grant codec_ready codec_stop codec_node_status codec_origin
  acoustic_frame acoustic_frame_auth
  json_decode json_encode keys
  nmea micromodem_driver evologics_driver
  mission
)

usage() {
  sed -n '2,14p' "$SCRIPT" | sed 's/^# \{0,1\}//'
  exit 2
}

bound=(-max_total_time=60)
bound_text="60 s per target"
if [ $# -gt 0 ]; then
  case "$1" in
    --runs)
      [ $# -ge 2 ] && [[ "$2" =~ ^[0-9]+$ ]] || usage
      bound=(-runs="$2"); bound_text="$2 inputs per target"; shift 2 ;;
    -h|--help) usage ;;
    *)
      [[ "$1" =~ ^[0-9]+$ ]] || usage
      bound=(-max_total_time="$1"); bound_text="$1 s per target"; shift ;;
  esac
fi
if [ $# -gt 0 ]; then
  for t in "$@"; do
    [[ " ${TARGETS[*]} " == *" $t "* ]] || { echo "fuzz/run.sh: no target $t (have: ${TARGETS[*]})" >&2; exit 2; }
  done
  TARGETS=("$@")
fi

if ! cargo +nightly --version >/dev/null 2>&1; then
  echo "fuzz/run.sh: SKIPPED: no nightly Rust toolchain (rustup toolchain install nightly); the stable fallback is cargo test --release --test fuzz_inputs" >&2
  exit 3
fi
if ! cargo fuzz --version >/dev/null 2>&1 && [ "${FUZZ_INSTALL:-0}" = 1 ]; then
  echo "fuzz/run.sh: installing cargo-fuzz (FUZZ_INSTALL=1)"
  cargo install cargo-fuzz --locked || { echo "fuzz/run.sh: cargo install cargo-fuzz failed" >&2; exit 3; }
fi
if ! cargo fuzz --version >/dev/null 2>&1; then
  echo "fuzz/run.sh: SKIPPED: cargo-fuzz is not installed (cargo install cargo-fuzz --locked); the stable fallback is cargo test --release --test fuzz_inputs" >&2
  exit 3
fi

SANITIZER=${FUZZ_SANITIZER:-none}
TARGET_DIR=${FUZZ_TARGET_DIR:-$FUZZ_DIR/target}
RSS=${FUZZ_RSS_LIMIT_MB:-2048}
TIMEOUT=${FUZZ_TIMEOUT_S:-10}
TRIPLE=$(rustc +nightly -vV | sed -n 's/^host: //p')
BIN_DIR=$TARGET_DIR/$TRIPLE/release

echo "fuzz/run.sh: building ${#TARGETS[@]} target(s) (sanitizer $SANITIZER)"
build_start=$(date +%s)
build_args=(-s "$SANITIZER" --target-dir "$TARGET_DIR")
if [ ${#TARGETS[@]} -eq 1 ]; then build_args+=("${TARGETS[0]}"); fi
if ! cargo +nightly fuzz build "${build_args[@]}"; then
  echo "fuzz/run.sh: the build failed" >&2
  exit 2
fi
echo "fuzz/run.sh: built in $(( $(date +%s) - build_start )) s; running $bound_text, one job each"

# Extra libFuzzer options per target: longer inputs for the byte streams (past the drivers' line
# bounds: 1024 bytes Micro-Modem, 2304 EvoLogics), a dictionary where one helps.
extra_args() {
  case "$1" in
    nmea) echo "-max_len=2048 -dict=$FUZZ_DIR/dict/nmea.dict" ;;
    micromodem_driver) echo "-max_len=4096 -dict=$FUZZ_DIR/dict/nmea.dict" ;;
    evologics_driver) echo "-max_len=6144 -dict=$FUZZ_DIR/dict/evologics.dict" ;;
    mission) echo "-max_len=4096 -dict=$FUZZ_DIR/dict/mission.dict" ;;
    keys|json_decode|json_encode) echo "-max_len=2048 -dict=$FUZZ_DIR/dict/keys.dict" ;;
    *) echo "-max_len=512" ;;
  esac
}

failed=()
summary=()
total_start=$(date +%s)
for t in "${TARGETS[@]}"; do
  work=$TARGET_DIR/corpus-work/$t
  artifacts=$FUZZ_DIR/artifacts/$t
  log=$TARGET_DIR/logs/$t.log
  mkdir -p "$work" "$artifacts" "$(dirname "$log")"
  start=$(date +%s.%N)
  # shellcheck disable=SC2046
  seeds=()
  [ -d "$FUZZ_DIR/corpus/$t" ] && seeds=("$FUZZ_DIR/corpus/$t")
  "$BIN_DIR/$t" "$work" "${seeds[@]}" "${bound[@]}" \
    -rss_limit_mb="$RSS" -malloc_limit_mb="$RSS" -timeout="$TIMEOUT" \
    -artifact_prefix="$artifacts/" -print_final_stats=1 $(extra_args "$t") >"$log" 2>&1
  status=$?
  end=$(date +%s.%N)
  wall=$(awk -v a="$start" -v b="$end" 'BEGIN { printf "%.1f", b - a }')
  runs=$(sed -n 's/^stat::number_of_executed_units: *//p' "$log" | tail -1)
  eps=$(awk -v n="${runs:-0}" -v a="$start" -v b="$end" 'BEGIN { if (b > a && n > 0) printf "%d", n / (b - a) }')
  corp=$(grep -Eo 'corp: [0-9]+/[0-9]+[a-zA-Z]*' "$log" | tail -1 | sed 's/corp: //')
  if [ "$status" -eq 0 ]; then
    result=ok
  else
    result="FOUND (exit $status): $(grep -m1 -E 'panicked|ERROR: libFuzzer|deadly signal|out-of-memory|timeout' "$log" | cut -c1-120)"
    failed+=("$t")
  fi
  summary+=("$(printf '%-22s %10s %8s %8s %12s  %s' "$t" "${runs:-?}" "$wall" "${eps:-?}" "${corp:-?}" "$result")")
  echo "${summary[-1]}"
  if [ "$status" -ne 0 ]; then
    echo "---- $t: the end of $log ----"
    tail -40 "$log"
    echo "---- reproduce: $BIN_DIR/$t $artifacts/<crash file>  (or: cd fuzz && cargo +nightly fuzz run -s $SANITIZER $t $artifacts/<crash file>)"
  fi
done

echo
echo "fuzz/run.sh: $bound_text, ${#TARGETS[@]} target(s) in $(( $(date +%s) - total_start )) s"
printf '%-22s %10s %8s %8s %12s  %s\n' target inputs wall_s exec/s corpus result
printf '%s\n' "${summary[@]}"
if [ ${#failed[@]} -gt 0 ]; then
  echo "fuzz/run.sh: FAILED: ${failed[*]} (reproducers under fuzz/artifacts/)"
  exit 1
fi
echo "fuzz/run.sh: no target found anything"
exit 0
