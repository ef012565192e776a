# Two commands do all set-up on a fresh machine: `make demo` (renders the demo image) and `make test`.
#
# Three venvs, each made and filled by its own rule (nothing installed by hand):
#   .venv            Python 3.11, requirements.txt (bpy 5.0.1): the whole suite, the demo, the benchmarks;
#   .venv-py313      Python 3.13, requirements-py313.txt (bpy 5.3.1): tests/addon again, bench/bench_cycles.py;
#   .venv-blender42  Python 3.11, requirements-blender42.txt (bpy 4.2 LTS): only test_package.py's install of the
#                    zip into the oldest Blender blender_manifest.toml names.
# The interpreters: scripts/find_python.sh (pythonX.Y on PATH, else pyenv's); PYTHON311= / PYTHON313= override.
# Where one is missing, `make test` and `make extension` stop at once and say which (the zip ships and the tests
# prove wheels for both Pythons; neither is dropped silently).
PYTHON311 ?= $(shell bash scripts/find_python.sh 3.11)
PYTHON313 ?= $(shell bash scripts/find_python.sh 3.13)
VENV := .venv
VENV313 := .venv-py313
VENV42 := .venv-blender42
PY := $(VENV)/bin/python
PY313 := $(VENV313)/bin/python
PY42 := $(VENV42)/bin/python
PIP_INSTALL = -m pip install -q --disable-pip-version-check
NATIVE_SOURCES := $(shell find native -path native/build -prune -o -type f \( -name '*.cpp' -o -name '*.h' -o -name '*.py' -o -name CMakeLists.txt -o -name pyproject.toml \) -print)
ADDON_SOURCES := __init__.py blender_manifest.toml requirements-extension.txt scripts/build_extension.sh $(shell find addon -name '*.py')

.PHONY: setup setup-py313 test demo bench bench-cycles extension clean
setup: $(VENV)/.stamp-native
setup-py313: $(VENV313)/.stamp-native

.stamp-system: scripts/install_system_packages.sh
	bash scripts/install_system_packages.sh
	touch $@

# $(call venv,interpreter,X.Y,venv,requirements file): creates the venv if needed and installs the pins
# (Debian's own interpreters make venvs only with their pythonX.Y-venv package, installed here where missing).
define venv
	@test -n "$(1)" || { echo "make: Python $(2) not found (python$(2) on PATH or ~/.pyenv/versions/$(2).*): install it (Debian's python$(2) where apt has it, else pyenv install $(2)) or pass PYTHON$(subst .,,$(2))=/path/to/python$(2)" >&2; exit 1; }
	$(1) -c "import ensurepip" 2>/dev/null || bash scripts/install_system_packages.sh python$(2)-venv
	test -x $(3)/bin/python || $(1) -m venv $(3)
	$(3)/bin/python $(PIP_INSTALL) -r $(4)
	touch $(3)/.stamp-requirements
endef

$(VENV)/.stamp-requirements: requirements.txt requirements-extension.txt .stamp-system
	$(call venv,$(PYTHON311),3.11,$(VENV),requirements.txt)

$(VENV313)/.stamp-requirements: requirements-py313.txt requirements-extension.txt .stamp-system
	$(call venv,$(PYTHON313),3.13,$(VENV313),requirements-py313.txt)

$(VENV42)/.stamp-requirements: requirements-blender42.txt
	$(call venv,$(PYTHON311),3.11,$(VENV42),requirements-blender42.txt)

# The engine built into a venv (each Python builds in its own native/build/<wheel tag>).
%/.stamp-native: %/.stamp-requirements $(NATIVE_SOURCES)
	$*/bin/python $(PIP_INSTALL) --no-build-isolation --no-deps ./native
	touch $@

# The whole suite under Blender 5.0 (Python 3.11; test_package.py also installs the zip into Blender 4.2), then the
# add-on tests again under Blender 5.3 (Python 3.13); both legs run, and make test fails if either did. The tests
# install the extension zip, so it is built first.
test: setup setup-py313 $(VENV42)/.stamp-requirements dist/.stamp-extension
	status=0; \
	SPLATRAY_OLDEST_BLENDER_PYTHON=$(PY42) $(PY) -m pytest -c tests/pytest.ini -q tests || status=1; \
	$(PY313) -m pytest -c tests/pytest.ini -q tests/addon || status=1; \
	exit $$status

# The demo: demo_files/build_demo.py builds out/demo.blend (the seal on a floor, a mirror, a glass sphere,
# lights) and the Splatray engine renders it headless through the add-on.
demo: setup
	mkdir -p out
	$(PY) demo_files/build_demo.py demo_files/seal.splat out/demo.blend
	$(PY) -m splatray.blender render out/demo.blend --out out
	@echo "demo image: out/demo_0001.png"

$(VENV)/.stamp-bench: bench/requirements.txt $(VENV)/.stamp-requirements
	# Mitsuba (the peer) JIT-compiles through the system LLVM: libLLVM-15 on Debian 12.
	bash scripts/install_system_packages.sh libllvm15
	$(PY) $(PIP_INSTALL) -r bench/requirements.txt
	touch $@

$(VENV313)/.stamp-bench: bench/requirements-py313.txt $(VENV313)/.stamp-requirements
	$(PY313) $(PIP_INSTALL) -r bench/requirements-py313.txt
	touch $@

# bench/bench_cycles.py against Blender 5.3's Cycles (about 20 minutes on 2 shared cores; docs/bench_cycles.md).
bench-cycles: setup-py313 $(VENV313)/.stamp-bench
	nice -n 10 $(PY313) bench/bench_cycles.py

bench: setup $(VENV)/.stamp-bench bench-cycles
	# Issue 6's run, which also trains the lego scenes bench_volume.py renders (volume, then kbuffer: 40 minutes).
	$(PY) bench/bench_train_lego.py --method volume --no-peer
	for b in bench/bench_*.py; do [ $$b = bench/bench_cycles.py ] || $(PY) $$b || exit 1; done

# One zip for Blender 4.2 to 5.3: engine and dependency wheels for cp311 and cp313 (scripts/build_extension.sh).
extension: dist/.stamp-extension

dist/.stamp-extension: $(VENV)/.stamp-native $(VENV313)/.stamp-requirements $(ADDON_SOURCES) $(NATIVE_SOURCES)
	bash scripts/build_extension.sh $(PY) $(PY313)
	touch $@

clean:
	rm -rf native/build build dist $(VENV) $(VENV313) $(VENV42) .stamp-system
