#!/usr/bin/env bash
# Prints the path of a working CPython X.Y: `pythonX.Y` on PATH (Debian's system Python), else pyenv's
# (~/.pyenv/versions/X.Y*/bin/pythonX.Y, newest patch release first). Exits 1, printing nothing, when none runs.
# A candidate counts only if it runs and reports X.Y (a pyenv shim for a version not selected fails to run).
# Usage: scripts/find_python.sh 3.13
set -uo pipefail
version=${1:?usage: find_python.sh X.Y}
candidates=("$(command -v "python$version" 2>/dev/null)")
candidates+=($(ls -d "$HOME"/.pyenv/versions/"$version".*/bin/"python$version" 2>/dev/null | sort -rV))
for python in "${candidates[@]}"; do
  [ -n "$python" ] || continue
  if [ "$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])' 2>/dev/null)" = "$version" ]; then
    # The interpreter itself, not a shim that may resolve differently later.
    "$python" -c 'import sys; print(sys.executable)'
    exit 0
  fi
done
exit 1
