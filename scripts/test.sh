#!/usr/bin/env bash
# The whole test suite, from a fresh machine: set up .venv, then run pytest on tests/ and src/.
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
bash "$root/scripts/bootstrap.sh"
cd "$root"
exec .venv/bin/python -m pytest -q tests src "$@"
