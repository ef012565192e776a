# Two commands do all set-up on a fresh machine: `make demo` (renders the demo image) and `make test`.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
PY := $(VENV)/bin/python
NATIVE_SOURCES := $(shell find native -path native/build -prune -o -type f \( -name '*.cpp' -o -name '*.h' -o -name '*.py' -o -name CMakeLists.txt -o -name pyproject.toml \) -print)
ADDON_SOURCES := __init__.py blender_manifest.toml scripts/build_extension.sh $(shell find addon -name '*.py')

.PHONY: setup test demo bench extension clean
setup: $(VENV)/.stamp-native

.stamp-system: scripts/install_system_packages.sh
	bash scripts/install_system_packages.sh
	touch $@

$(VENV)/.stamp-requirements: requirements.txt .stamp-system
	test -x $(PY) || $(PYTHON) -m venv $(VENV)
	$(PY) -m pip install -q --disable-pip-version-check -r requirements.txt
	touch $@

$(VENV)/.stamp-native: $(VENV)/.stamp-requirements $(NATIVE_SOURCES)
	$(PY) -m pip install -q --disable-pip-version-check --no-build-isolation --no-deps ./native
	touch $@

# The tests install the extension zip into Blender (tests/addon/test_package.py), so it is built first.
test: setup dist/.stamp-extension
	$(PY) -m pytest -c tests/pytest.ini -q tests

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
	$(PY) -m pip install -q --disable-pip-version-check -r bench/requirements.txt
	touch $@

bench: setup $(VENV)/.stamp-bench
	# Issue 6's run, which also trains the lego scenes bench_volume.py renders (volume, then kbuffer: 40 minutes).
	$(PY) bench/bench_train_lego.py --method volume --no-peer
	for b in bench/bench_*.py; do $(PY) $$b || exit 1; done

extension: dist/.stamp-extension

dist/.stamp-extension: $(VENV)/.stamp-native $(ADDON_SOURCES)
	bash scripts/build_extension.sh $(PY)
	touch $@

clean:
	rm -rf native/build build dist $(VENV) .stamp-system
