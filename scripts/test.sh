#!/usr/bin/env bash
# The test suite, from a fresh machine: set up .venv, then run pytest on tests/ and src/.
#   scripts/test.sh            everything (the README's test command and CI)
#   scripts/test.sh --quick    every package and node executable, no distributed line
#                              (-m "not slow"; a few minutes)
# Further arguments go to pytest (pytest.ini: markers, the timeout backstop), e.g. a test
# file or -k EXPR; they go to both parts below.
#
# Two parts run at once, each with its own summary:
# * the real-time runs (-m realtime), one at a time at normal priority: they hold deadlines
#   in wall-clock ms and samples, which a machine loaded by more of them misses (seen: two
#   side by side on 2 cores failed 4 of 22);
# * everything else, which runs in lockstep or in no time at all and whose results do not
#   depend on the machine's speed, on pytest-xdist workers (TEST_WORKERS, default the
#   cores) at the lowest CPU priority (nice 19), so that it takes only the CPU the real-time
#   runs leave. Each worker has its own ROS_DOMAIN_ID; tests/conftest.py says how the tests
#   are shared out. TEST_WORKERS=0 runs them in one process.
# --quick is the second part alone.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
quick=0
if [ "${1:-}" = "--quick" ]; then
  quick=1
  shift
fi
workers="${TEST_WORKERS:-$(nproc)}"
batch=(-m "not realtime")
[ "$quick" = 1 ] && batch=(-m "not slow")
[ "$workers" != 0 ] && batch+=(-n "$workers" --dist loadgroup)
pytest=(.venv/bin/python -m pytest -q)

# pytest's exit code 5 is "no test collected" (arguments that select only one part's tests).
ok() { [ "$1" = 0 ] || [ "$1" = 5 ]; }

if [ "$quick" = 1 ]; then
  exec "${pytest[@]}" "${batch[@]}" "$@"
fi
log="$(mktemp -t tank_tests_batch.XXXXXX)"
trap 'rm -f "$log"' EXIT
# -rs (pytest.ini): each summary names every skipped test and why (e.g. the tests across
# network namespaces where ip netns needs root), so the output says which tests ran.
# In a process group of its own (job control on for this one job), so that an interrupt of
# this script reaches it as SIGINT and its tests stop what they started.
set -m
nice -n 19 "${pytest[@]}" "${batch[@]}" "$@" > "$log" 2>&1 &
batch_pid=$!
set +m
trap 'kill -INT -- "-$batch_pid" 2>/dev/null; wait "$batch_pid"; exit 130' INT TERM
echo "== the real-time runs, one at a time (the other tests run meanwhile, niced) =="
realtime=0
"${pytest[@]}" -m realtime "$@" || realtime=$?
batch_code=0
wait "$batch_pid" || batch_code=$?
trap - INT TERM
echo
echo "== every other test, on ${workers} workers =="
cat "$log"
echo
echo "scripts/test.sh: real-time runs exit ${realtime}, every other test exit ${batch_code}"
if ok "$realtime" && ok "$batch_code" && ! { [ "$realtime" = 5 ] && [ "$batch_code" = 5 ]; }; then
  exit 0
fi
[ "$realtime" = 5 ] && [ "$batch_code" = 5 ] && exit 5
exit 1
