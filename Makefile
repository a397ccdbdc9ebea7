# Two entry points for a fresh machine with Python 3.11: `make demo` and `make test`
# (`make check`: the lint and the fast tests, the loop while editing).
# Both create .venv on first use from the pinned constraints.txt.
PYTHON ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
export AMENT_PREFIX_PATH := $(CURDIR)/$(VENV)
export PYTHONDONTWRITEBYTECODE := 1

.PHONY: demo view test check lint venv clean

$(STAMP): setup.py constraints.txt package.xml
	test -x $(BIN)/python || $(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade 'pip>=24'
	$(BIN)/python -m pip install --quiet -c constraints.txt -e '.[ros,train,dev]'
	# An editable install skips setup.py's data_files: lay out the ament share directory
	# as `colcon build --symlink-install` would, so get_package_share_directory() works.
	mkdir -p $(VENV)/share/ament_index/resource_index/packages $(VENV)/share/edgefbg_ros
	touch $(VENV)/share/ament_index/resource_index/packages/edgefbg_ros
	ln -sfn $(CURDIR)/package.xml $(CURDIR)/config $(CURDIR)/models $(VENV)/share/edgefbg_ros/
	touch $(STAMP)

venv: $(STAMP)

demo: $(STAMP)
	$(BIN)/edgefbg demo --seconds 10 -o runs/demo

# The demo with the live page (docs/viewer.md): open the URL it prints; ends after 120 s.
view: $(STAMP)
	$(BIN)/edgefbg demo --view --seconds 120 -o runs/view

lint: $(STAMP)
	$(BIN)/ruff check .

test: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q --durations=20 test

# The edit-test loop: the lint and every test not marked `slow` (pytest.ini). CI runs
# `make test`, which includes these.
check: $(STAMP)
	$(BIN)/ruff check .
	$(BIN)/python -m pytest -q -m 'not slow' --durations=10 test

clean:
	rm -rf $(VENV) build install log *.egg-info
