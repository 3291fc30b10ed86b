#!/usr/bin/env bash
# The Python client's CI, after the Rust release build (`.ci/run` calls it): installs navstack_client
# with its test extras into a venv, runs its unit tests, then checks it live against a real run:
#   1. `navstack run` (the built-in default mission, lockstep) listening on a free loopback port;
#   2. `navstack echo` and `python -m navstack_client echo` on everything of the mission, and both on
#      the clock's grants to the evaluator and its readies (`sim/@grant/evaluator`,
#      `sim/@ready/evaluator`: verbatim chunks, which `**` never matches);
#   3. the two outputs compared line by line (matched by key and origin), and both against the run's
#      run.mcap; then every sample of that run.mcap decoded by the Python decoders (pytest).
# Only 127.0.0.1 is used. Every wait is bounded; everything started here is stopped on exit.
#
# Environment: NAVSTACK (the binary; default target/release/navstack), PYTHON (default python3.11),
# PY_VENV (default target/py-venv), KEEP_TMP=1 keeps the run's directory.
set -euo pipefail

here="$(cd "$(dirname "${BASH_SOURCE[0]}")" && pwd)"
root="$(cd "$here/../.." && pwd)"
navstack="${NAVSTACK:-$root/target/release/navstack}"
python="${PYTHON:-python3.11}"
venv="${PY_VENV:-$root/target/py-venv}"
started=$SECONDS

step() { printf '\n== python client: %s (%ds)\n' "$*" "$((SECONDS - started))"; }

if [ ! -x "$navstack" ]; then
    echo "no navstack binary at $navstack (build it first: cargo build --release)" >&2
    exit 1
fi
if ! command -v "$python" >/dev/null 2>&1; then
    python=python3
fi
"$python" -c 'import sys; assert sys.version_info >= (3, 11), sys.version' ||
    { echo "navstack_client needs Python >= 3.11 ($python is older)" >&2; exit 1; }

tmp="$(mktemp -d "${TMPDIR:-/tmp}/navstack-pyclient.XXXXXX")"
pids=()
cleanup() {
    local status=$?
    for pid in "${pids[@]}"; do
        kill -TERM "$pid" 2>/dev/null || true
    done
    for pid in "${pids[@]}"; do
        for _ in $(seq 50); do
            kill -0 "$pid" 2>/dev/null || break
            sleep 0.1
        done
        kill -KILL "$pid" 2>/dev/null || true
    done
    if [ "$status" -ne 0 ] || [ "${KEEP_TMP:-0}" = 1 ]; then
        echo "python client: the live run's files are in $tmp" >&2
    else
        rm -rf "$tmp"
    fi
    exit "$status"
}
trap cleanup EXIT
trap 'exit 130' INT TERM

step "venv and install ($venv)"
if [ ! -x "$venv/bin/python" ]; then
    if ! "$python" -m venv "$venv"; then
        # Debian's Python keeps ensurepip in a package of its own.
        rm -rf "$venv"
        if [ "$(id -u)" = 0 ] && command -v apt-get >/dev/null 2>&1; then
            minor="$("$python" -c 'import sys; print(f"{sys.version_info[0]}.{sys.version_info[1]}")')"
            apt-get install -y -qq "python$minor-venv" >/dev/null 2>&1 ||
                (apt-get update -qq && apt-get install -y -qq "python$minor-venv" python3-venv)
            "$python" -m venv "$venv"
        else
            echo "cannot make a venv with $python (install its venv module)" >&2
            exit 1
        fi
    fi
fi
py="$venv/bin/python"
# Built from a copy, so that the build leaves nothing in the source tree (and nothing stale is built).
mkdir "$tmp/package"
cp -r "$here/pyproject.toml" "$here/README.md" "$here/src" "$tmp/package/"
"$py" -m pip install --quiet --disable-pip-version-check --force-reinstall --no-deps "$tmp/package"
"$py" -m pip install --quiet --disable-pip-version-check "$tmp/package[test]"
"$py" -c 'import navstack_client, zenoh; print("navstack_client", navstack_client.__version__, "wire version", navstack_client.WIRE_VERSION)'

step "unit tests"
# Run from outside the source tree, so that the installed package is the one tested.
(cd "$here/tests" && "$py" -m pytest -q -p no:cacheprovider .)

alive() { kill -0 "$1" 2>/dev/null; }

# Waits (at most $2 s) for the process $1 to end; its status in $waited.
wait_for() {
    local pid=$1 limit=$2 t0=$SECONDS
    while alive "$pid"; do
        if [ $((SECONDS - t0)) -ge "$limit" ]; then
            echo "process $pid still running after ${limit}s" >&2
            return 1
        fi
        sleep 0.1
    done
    waited=0
    wait "$pid" || waited=$?
}

# Waits (at most 10 s) until the files named stop growing for half a second: the echoes have printed
# what they had queued.
wait_quiet() {
    local before="" now t0=$SECONDS
    while [ $((SECONDS - t0)) -lt 10 ]; do
        now="$(stat -c %s "$@" | tr '\n' ' ')"
        [ "$now" = "$before" ] && return 0
        before="$now"
        sleep 0.5
    done
}

step "live run"
port="$("$py" -c 'import socket; s = socket.socket(); s.bind(("127.0.0.1", 0)); print(s.getsockname()[1])')"
endpoint="tcp/127.0.0.1:$port"
"$navstack" run --listen "$endpoint" --out "$tmp/run" >"$tmp/run.log" 2>&1 &
run_pid=$!
pids+=("$run_pid")
t0=$SECONDS
until (exec 3<>"/dev/tcp/127.0.0.1/$port") 2>/dev/null; do
    alive "$run_pid" || { cat "$tmp/run.log" >&2; echo "the run exited before listening on $endpoint" >&2; exit 1; }
    [ $((SECONDS - t0)) -lt 30 ] || { echo "nothing listens on $endpoint after 30 s" >&2; exit 1; }
    sleep 0.02
done
echo "the run's router listens on $endpoint"

echo_pids=()
start_echo() { # name, then the echo command
    local name=$1
    shift
    timeout 120 "$@" >"$tmp/$name.jsonl" 2>"$tmp/$name.err" &
    echo_pids+=($!)
    pids+=($!)
}
start_echo rust-all "$navstack" echo --connect "$endpoint" --mission default
start_echo py-all "$py" -m navstack_client echo --connect "$endpoint" --mission default
start_echo rust-grant "$navstack" echo sim/@grant/evaluator --connect "$endpoint" --mission default
start_echo py-grant "$py" -m navstack_client echo sim/@grant/evaluator --connect "$endpoint" --mission default
start_echo rust-ready "$navstack" echo sim/@ready/evaluator --connect "$endpoint" --mission default
start_echo py-ready "$py" -m navstack_client echo sim/@ready/evaluator --connect "$endpoint" --mission default

wait_for "$run_pid" 150 || exit 1
run_status=$waited
tail -n 25 "$tmp/run.log"
if [ "$run_status" -ne 0 ]; then
    echo "navstack run failed ($run_status)" >&2
    exit 1
fi
echo "the run ended after $((SECONDS - t0)) s"
wait_quiet "$tmp"/*.jsonl
for pid in "${echo_pids[@]}"; do
    kill -TERM "$pid" 2>/dev/null || true
done
for i in "${!echo_pids[@]}"; do
    wait_for "${echo_pids[$i]}" 15 || exit 1
    if [ "$waited" -ne 0 ]; then
        echo "echo $i exited with $waited" >&2
        cat "$tmp"/*.err >&2
        exit 1
    fi
done
for name in rust-all py-all rust-grant py-grant rust-ready py-ready; do
    echo "$name: $(wc -l <"$tmp/$name.jsonl") lines; $(head -c 600 "$tmp/$name.err")"
done

step "compare: everything of the mission"
"$py" "$here/tools/compare_echoes.py" --rust "$tmp/rust-all.jsonl" --python "$tmp/py-all.jsonl" \
    --mcap "$tmp/run/run.mcap"

step "compare: the clock's grants to the evaluator and its readies"
"$py" "$here/tools/compare_echoes.py" --rust "$tmp/rust-grant.jsonl" --python "$tmp/py-grant.jsonl"
"$py" "$here/tools/compare_echoes.py" --rust "$tmp/rust-ready.jsonl" --python "$tmp/py-ready.jsonl"

step "every sample of the live run's run.mcap, decoded in Python"
(cd "$here/tests" && NAVSTACK_RUN_MCAP="$tmp/run/run.mcap" \
    "$py" -m pytest -q -p no:cacheprovider test_recording.py -k "not committed")

step "done"
