#!/usr/bin/env bash
# An install's time and size as a new user meets them: a fresh clone of this checkout's HEAD, a fresh virtual
# environment, an empty pip cache. Usage: experiments/bench_install.sh [EXTRAS [REPEATS]]
#   experiments/bench_install.sh "" 3      # the default install (pip install -e .), three times
#   experiments/bench_install.sh dev 1     # what the tests need (pip install -e ".[dev]")
set -euo pipefail
extras="${1:-}"
repeats="${2:-3}"
source="$(cd "$(dirname "$0")/.." && pwd)"
for _ in $(seq "$repeats"); do
    work="$(mktemp -d)"
    git clone -q "$source" "$work/clone"
    python3 -m venv "$work/venv"
    load="$(cut -d' ' -f1 /proc/loadavg)"
    start="$(date +%s.%N)"
    # pip's warnings (e.g. of an index folder a machine's pip config names) to a log, shown if it fails
    PIP_CACHE_DIR="$work/cache" "$work/venv/bin/pip" install -q -e "$work/clone${extras:+[$extras]}" \
        2> "$work/pip.log" || { cat "$work/pip.log"; exit 1; }
    end="$(date +%s.%N)"
    size="$(du -sm "$work/venv" | cut -f1)"
    python3 -c "print(f'pip install -e .${extras:+[$extras]}: {$end - $start:.0f} s, $size MB in the venv (load $load before)')"
    rm -rf "$work"
done
