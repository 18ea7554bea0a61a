#!/usr/bin/env bash
# The whole test suite, from a fresh machine: set up .venv, then run pytest on tests/ and src/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
# -rs: the summary names every skipped test and why (e.g. the tests across network
# namespaces where ip netns needs root), so the output says which tests ran.
exec .venv/bin/python -m pytest -q -rs tests src "$@"
