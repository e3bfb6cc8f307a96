# Set-up and the two entry points of the README: `make demo` and `make test`.
PYTHON ?= python3
VENV := .venv
PY := $(VENV)/bin/python
STAMP := $(VENV)/.installed
export MUJOCO_GL ?= egl

.PHONY: install demo test clean

install: $(STAMP)

# torch==2.13.0 (CPU) comes from the wheel on this machine's disk through pip's
# configured constraints; constraints.txt pins the whole tested set.
$(STAMP): pyproject.toml constraints.txt
	$(PYTHON) -m venv $(VENV)
	$(PY) -m pip install --quiet --disable-pip-version-check -c constraints.txt -e '.[dev]'
	touch $(STAMP)

demo: $(STAMP)
	$(VENV)/bin/dynamoma info
	$(VENV)/bin/dynamoma render --out out/robot.png
	$(PY) examples/handover.py --out out/handover

test: $(STAMP)
	$(PY) -m pytest -q

clean:
	rm -rf $(VENV) out
