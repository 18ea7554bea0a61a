#!/usr/bin/env bash
# The whole test suite, from a fresh machine: set up .venv, then run pytest on tests/ and src/.
# The bad-input matrix runs in a pytest process of its own: it injects into two system runs
# from this process's ROS graph, and a process that has made and closed many ROS contexts
# before (the rest of the suite) was seen to miss its discovery here.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
status=0
.venv/bin/python -m pytest -q tests src --deselect tests/test_system_bad_input.py "$@" || status=$?
.venv/bin/python -m pytest -q tests/test_system_bad_input.py "$@" || status=$?
exit "$status"
