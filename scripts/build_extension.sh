#!/usr/bin/env bash
# Builds the Blender extension zip: dist/splatray-<version>.zip (see docs/blender.md), one zip for every Python
# given (Blender 4.2 to 5.0 run Python 3.11, 5.1 and later 3.13; Blender installs the wheels for its own):
#
#  1. per Python, the engine wheel, with its own build directory (never native/build, which `make setup` uses),
#  2. auditwheel repair, which bundles libembree and libtbb into each wheel (needs patchelf),
#  3. per Python, the wheels of requirements-extension.txt (the runtime dependencies Blender does not ship),
#  4. a staged copy of the add-on (manifest, __init__.py, addon/, wheels/) built into a zip by Blender's own
#     extension builder (blender_ext.py from the bpy wheel), which also validates the manifest.
#
# Usage: scripts/build_extension.sh [PYTHON...]   (default .venv/bin/python). Each PYTHON builds the engine for
# its own version (it needs nanobind and scikit-build-core); the first also runs the tools: bpy, auditwheel,
# patchelf. Environment: SPLATRAY_EXT_BUILD (intermediate files, default build/extension), SPLATRAY_EXT_DIST
# (default dist).
set -euo pipefail
cd "$(dirname "$0")/.."
ROOT=$(pwd)
[ $# -gt 0 ] || set -- "$ROOT/.venv/bin/python"
# Absolute, without resolving the venvs' symlinks (auditwheel runs tools from other directories).
PYTHONS=()
for python in "$@"; do PYTHONS+=("$(cd "$(dirname "$python")" && pwd)/$(basename "$python")"); done
PY=${PYTHONS[0]}
BUILD=$(realpath -m "${SPLATRAY_EXT_BUILD:-build/extension}")
DIST=$(realpath -m "${SPLATRAY_EXT_DIST:-dist}")
# name==version pins, comments and blank lines dropped.
mapfile -t DEPENDENCIES < <(sed -e 's/#.*//' -e 's/[[:space:]]//g' -e '/^$/d' requirements-extension.txt)

step() { printf '\n== %s\n' "$*"; }
die() { printf 'build_extension: error: %s\n' "$*" >&2; exit 1; }

"$PY" -c "import bpy" 2>/dev/null || die "$PY cannot import bpy (pip install bpy==5.0.1): the builder comes with it"
"$PY" -m auditwheel --version >/dev/null 2>&1 || die "$PY has no auditwheel (pip install auditwheel patchelf)"
"$PY" -c "import shutil, sys, os; sys.exit(0 if shutil.which('patchelf', path=os.path.dirname(sys.executable) + ':' + os.environ['PATH']) else 1)" \
  || die "patchelf not found (pip install patchelf)"
export PATH="$(dirname "$PY"):$PATH"
BLENDER_EXT=$("$PY" -c "import bpy, os; print(os.path.join(bpy.utils.system_resource('SCRIPTS'), 'addons_core', 'bl_pkg', 'cli', 'blender_ext.py'))" 2>/dev/null | tail -1)
[ -f "$BLENDER_EXT" ] || die "Blender's extension builder not found ($BLENDER_EXT)"

rm -rf "$BUILD/raw" "$BUILD/stage"
mkdir -p "$BUILD/raw" "$BUILD/stage/wheels" "$DIST"

for python in "${PYTHONS[@]}"; do
  version=$("$python" -c 'import sys; print("%d.%d" % sys.version_info[:2])') || die "$python does not run"
  tag=cp${version/./}
  step "Python $version: engine wheel (build directory $BUILD/cmake)"
  "$python" -c "import nanobind, scikit_build_core" 2>/dev/null \
    || die "$python lacks nanobind or scikit-build-core, which build the engine (make setup installs them)"
  "$python" -m pip wheel ./native -w "$BUILD/raw/$tag" --no-deps --no-build-isolation --disable-pip-version-check \
    --config-settings=build-dir="$BUILD/cmake/{wheel_tag}"

  step "Python $version: auditwheel repair (bundles Embree and TBB)"
  "$PY" -m auditwheel repair "$(ls "$BUILD/raw/$tag"/splatray-*.whl)" -w "$BUILD/stage/wheels"

  step "Python $version: dependency wheels: ${DEPENDENCIES[*]}"
  "$PY" -m pip download --disable-pip-version-check --no-deps --only-binary=:all: --python-version "$version" \
    --implementation cp --platform manylinux2014_x86_64 --platform manylinux_2_17_x86_64 \
    --platform manylinux_2_28_x86_64 -d "$BUILD/stage/wheels" "${DEPENDENCIES[@]}"
done

step "staging the add-on"
cp __init__.py "$BUILD/stage/"
cp -r addon "$BUILD/stage/"
find "$BUILD/stage" -name __pycache__ -prune -exec rm -rf {} +
"$PY" - "$ROOT/blender_manifest.toml" "$BUILD/stage" <<'PYTHON'
"""Copies the manifest with `wheels` listing exactly the wheels that were built, in a stable order."""
import pathlib, re, sys
source, stage = pathlib.Path(sys.argv[1]), pathlib.Path(sys.argv[2])
wheels = sorted(p.name for p in (stage / "wheels").glob("*.whl"))
listed = [f'  "./wheels/{name}",' for name in wheels]
text, count = re.subn(r"(?ms)^wheels = \[.*?^\]", "wheels = [\n" + "\n".join(listed) + "\n]", source.read_text())
if count != 1:
    sys.exit("build_extension: blender_manifest.toml has no `wheels = [...]` list to fill in")
declared = re.findall(r'"\./wheels/([^"]+)"', source.read_text())
if sorted(declared) != wheels:
    print(f"build_extension: note: blender_manifest.toml lists {declared}; the zip gets {wheels}", file=sys.stderr)
(stage / "blender_manifest.toml").write_text(text)
PYTHON

step "extension zip (Blender's builder)"
"$PY" "$BLENDER_EXT" build --source-dir "$BUILD/stage" --output-dir "$DIST"
"$PY" "$BLENDER_EXT" validate "$(ls -t "$DIST"/splatray-*.zip | head -1)"
ls -l "$DIST"/splatray-*.zip
