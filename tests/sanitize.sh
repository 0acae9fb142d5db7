#!/bin/bash
# The compiled core (src/fmukf/engine/*.c) and the exported estimator (src/fmukf/export/*.c)
# under AddressSanitizer and UndefinedBehaviorSanitizer, driven by the tests given (default:
# the engine and export tests): the libraries build into their own cache with the sanitizer
# flags (and -DFE_CHECK_ARENA, the core's scratch-arena bound), Python runs with the runtimes
# preloaded, and the first report fails the run. Leaks are not checked in Python (its own
# would drown them); tests/test_export.py builds the C host (tests/export_host/host.c) with
# these flags and runs it with detect_leaks=1, so its runs over exported FMUs check them (also
# after a failed instantiate).
# usage: tests/sanitize.sh [pytest arguments] [tests]   (from the repository root; `tests`
# runs the whole suite). The whole suite passes this way but
# tests/test_isolation.py, whose FMUs crash on purpose: ASan reports their SIGSEGV itself.
set -euo pipefail
export FMUKF_CACHE_DIR="${FMUKF_SANITIZE_CACHE:-${TMPDIR:-/tmp}/fmukf-sanitize-cache}"
export CFLAGS="-fsanitize=address,undefined -fno-sanitize-recover=undefined -g -fno-omit-frame-pointer -DFE_CHECK_ARENA"
export ASAN_OPTIONS="detect_leaks=0:halt_on_error=1"
export UBSAN_OPTIONS="print_stacktrace=1:halt_on_error=1"
CC_BIN="${CC:-gcc}"
export LD_PRELOAD="$("$CC_BIN" -print-file-name=libasan.so):$("$CC_BIN" -print-file-name=libubsan.so)"
named=0
for a in "$@"; do [ -e "${a%%::*}" ] && named=1; done
if [ $named -eq 0 ]; then
    set -- "$@" tests/test_engine.py tests/test_engine_parameters.py tests/test_export.py
fi
exec "${PYTHON:-.venv/bin/python}" -m pytest -p no:cacheprovider -q "$@"
