# femgran — two user-facing targets: `make demo` and `make test`. Each does all the set-up it needs.
SHELL := /bin/bash
.ONESHELL:
.SHELLFLAGS := -eu -o pipefail -c

VENV   := .venv
PY     := $(VENV)/bin/python
STAMP  := $(VENV)/.femgran-installed
OUT    ?= results/demo
PYTEST_ARGS ?=

# Debian libraries the wheels load at run time: gmsh (GL/X client libraries) and VTK's off-screen
# rendering for pyvista (EGL with Mesa's software driver). Shared object -> Debian package.
SYSLIBS := libGLU.so.1:libglu1-mesa libGL.so.1:libgl1 libX11.so.6:libx11-6 libXext.so.6:libxext6 \
  libXrender.so.1:libxrender1 libXcursor.so.1:libxcursor1 libXfixes.so.3:libxfixes3 \
  libXft.so.2:libxft2 libXinerama.so.1:libxinerama1 libfontconfig.so.1:libfontconfig1 \
  libgomp.so.1:libgomp1 libEGL.so.1:libegl1 libEGL_mesa.so.0:libegl-mesa0

.PHONY: demo test setup sysdeps lint clean

demo: setup
	@$(VENV)/bin/femgran demo --out $(OUT)

test: setup
	@$(PY) -m pytest $(PYTEST_ARGS)

setup: sysdeps $(STAMP)

# Installs the missing Debian libraries (as root with apt-get), or says which ones are missing.
sysdeps:
	@missing=""
	for pair in $(SYSLIBS); do
	  lib=$${pair%%:*}; pkg=$${pair##*:}
	  if ! /sbin/ldconfig -p 2>/dev/null | grep -q "$$lib"; then missing="$$missing $$pkg"; fi
	done
	if [ -n "$$missing" ]; then
	  if [ "$$(id -u)" = 0 ] && command -v apt-get >/dev/null; then
	    echo "femgran set-up: installing Debian libraries:$$missing"
	    apt-get update -qq && DEBIAN_FRONTEND=noninteractive apt-get install -y -qq $$missing >/dev/null
	  else
	    echo "femgran set-up: missing system libraries; install the Debian packages:$$missing" >&2
	    exit 1
	  fi
	fi

# Creates .venv from a Python >= 3.12 found on this machine and installs femgran editable with its
# test extra. Re-runs only when pyproject.toml changes (or the venv is gone).
$(STAMP): pyproject.toml
	@ok() { "$$1" -c 'import sys, venv, ensurepip; sys.exit(sys.version_info < (3, 12))' 2>/dev/null; }
	pick=""
	if [ -x "$(PY)" ] && ok "$(PY)"; then pick=existing; fi
	if [ -z "$$pick" ]; then
	  cands=""
	  for v in 3.14 3.13 3.12; do c=$$(command -v python$$v || true); cands="$$cands $$c"; done
	  root=$${PYENV_ROOT:-$$HOME/.pyenv}
	  for c in $$(ls -d $$root/versions/3.1[2-9]*/bin/python3 2>/dev/null | sort -rV); do cands="$$cands $$c"; done
	  cands="$$cands $$(command -v python3 || true) /usr/bin/python3"
	  for c in $$cands; do if [ -x "$$c" ] && ok "$$c"; then pick=$$c; break; fi; done
	  if [ -z "$$pick" ]; then
	    echo "femgran set-up: no Python >= 3.12 with venv found; install one, e.g. 'apt-get install python3.13 python3.13-venv' (Debian 13) or 'pyenv install 3.12'." >&2
	    exit 1
	  fi
	  echo "femgran set-up: creating $(VENV) with $$pick ($$($$pick -V))"
	  rm -rf $(VENV)
	  "$$pick" -m venv $(VENV)
	fi
	$(PY) -m pip install -q --upgrade pip
	$(PY) -m pip install -q -e '.[test]'
	touch $(STAMP)

lint: setup
	@$(VENV)/bin/ruff check femgran tests demos

clean:
	rm -rf $(VENV) results .pytest_cache
