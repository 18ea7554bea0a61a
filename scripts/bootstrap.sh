#!/usr/bin/env bash
# Create or update .venv at the repository root with every workspace package and dependency.
#
# Idempotent: when requirements.txt and the packages' metadata are unchanged since the last
# run, it only checks the stamp and returns in well under a second. The workspace packages
# are installed as regular (non-editable) packages because `ros2 run` needs their data files
# (ament index marker, lib/<pkg>/<exe>), which editable installs leave out; a change to any
# file under src/ changes the stamp and reinstalls them (a few seconds).
set -euo pipefail
root="$(cd "$(dirname "${BASH_SOURCE[0]}")/.." && pwd)"
venv="$root/.venv"
python="${PYTHON:-python3}"

# The stamp covers what changes an install: the pins and every file of the packages.
stamp_now="$(cd "$root" && find requirements.txt src -type f -not -path '*/__pycache__/*' \
  -not -path '*.egg-info*' -not -path '*/build/*' -print0 | sort -z | xargs -0 sha256sum \
  | sha256sum | cut -d' ' -f1)"
stamp_file="$venv/.bootstrap-stamp"
if [ -x "$venv/bin/python" ] && [ -f "$stamp_file" ] && [ "$(cat "$stamp_file")" = "$stamp_now" ]; then
  echo "bootstrap: .venv is up to date"
  exit 0
fi

[ -x "$venv/bin/python" ] || "$python" -m venv "$venv"
pip=("$venv/bin/python" -m pip --disable-pip-version-check -q)
"${pip[@]}" install -r "$root/requirements.txt"
pkg_args=()
for pkg in "$root"/src/*/; do
  [ -f "$pkg/setup.py" ] && pkg_args+=("$pkg")
done
"${pip[@]}" install --no-deps --force-reinstall --no-build-isolation "${pkg_args[@]}"
rm -rf "$root"/src/*/build "$root"/src/*/*.egg-info
# The venv is the workspace's install prefix: every venv Python gets AMENT_PREFIX_PATH (unless
# set), as sourcing a ROS workspace's setup script would, so ament_index_python finds the
# packages and `ros2 run` their executables.
site="$("$venv/bin/python" -c 'import sysconfig; print(sysconfig.get_paths()["purelib"])')"
echo "import os, sys; os.environ.setdefault('AMENT_PREFIX_PATH', sys.prefix)" \
  > "$site/tank_line_ament_prefix.pth"
echo "$stamp_now" > "$stamp_file"
echo "bootstrap: .venv ready ($("$venv/bin/python" --version))"
