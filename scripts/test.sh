#!/usr/bin/env bash
# The test suite, from a fresh machine: set up .venv, then run pytest on tests/ and src/.
#   scripts/test.sh            everything (the README's test command and CI)
#   scripts/test.sh --quick    every package and node executable, no distributed line
#                              (-m "not slow"; a few minutes)
# Further arguments go to pytest (pytest.ini: markers, the timeout backstop).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
args=()
if [ "${1:-}" = "--quick" ]; then
  shift
  args=(-m "not slow")
fi
# -rs (pytest.ini): the summary names every skipped test and why (e.g. the tests across
# network namespaces where ip netns needs root), so the output says which tests ran.
exec .venv/bin/python -m pytest -q "${args[@]}" "$@"
