# The two commands (README "Set-up and the two commands"):
#   make run    create .venv if missing, install topobench, run the main job (bench run)
#   make test   the same set-up with the test extras, then the suite (pytest)
# Both are idempotent: the install is redone only when pyproject.toml or the options below change (a stamp
# file in the virtual environment, keyed on their content), so a set-up run costs a second.
#
# Options (make VAR=value):
#   PYTHON      interpreter that creates the environment (>= 3.11; default python3)
#   VENV        the virtual environment (default .venv)
#   EXTRAS      extras installed by `make test` (default test,fast; CI: test,fast,colmap,ray,da3)
#   RUN_EXTRAS  extras installed by `make run` (default none)
#   PIP_EXTRA   one more `pip install` step after the project, e.g. "--no-deps depth-anything-3==0.1.1"
#   TORCH       the torch installed first on a machine without CUDA (default the CPU build torch==2.13.0);
#               TORCH_PIP_FLAGS adds pip options to that step (e.g. an index that serves CPU builds)
#   ARGS        arguments of `bench run` (default none: the main job)
#   PYTEST_ARGS arguments of pytest (default none: the whole suite, as configured in pyproject.toml)

PYTHON ?= python3
VENV ?= .venv
EXTRAS ?= test,fast
RUN_EXTRAS ?=
PIP_EXTRA ?=
TORCH ?= torch==2.13.0
TORCH_PIP_FLAGS ?=
ARGS ?=
PYTEST_ARGS ?=

BIN := $(VENV)/bin
PIP := $(BIN)/python -m pip

# content key of everything the installation depends on: a changed pyproject.toml or option reinstalls
# (POSIX cksum: no interpreter start-up on every make)
key = $(firstword $(shell { cat pyproject.toml; echo '$(1)|$(PIP_EXTRA)|$(TORCH)|$(TORCH_PIP_FLAGS)'; } | cksum))
slug = $(if $(1),$(subst $(comma),-,$(1)),base)
comma := ,
TEST_STAMP := $(VENV)/.topobench-$(call slug,$(EXTRAS))-$(call key,$(EXTRAS))
RUN_STAMP := $(VENV)/.topobench-$(call slug,$(RUN_EXTRAS))-$(call key,$(RUN_EXTRAS))

.PHONY: run test setup setup-test clean-venv

run: $(RUN_STAMP)
	$(BIN)/bench run $(ARGS)

test: $(TEST_STAMP)
	@# pytest exits 5 when it collected no test: that is a failure here, not a pass
	@$(BIN)/pytest $(PYTEST_ARGS); rc=$$?; \
	if [ $$rc -eq 5 ]; then echo "make test: pytest collected no tests: failing" >&2; exit 1; fi; exit $$rc

setup: $(RUN_STAMP)
setup-test: $(TEST_STAMP)

$(BIN)/python:
	@$(PYTHON) -c 'import sys; sys.exit(0 if sys.version_info >= (3, 11) else "topobench needs Python >= 3.11; this is " + sys.version.split()[0] + " (make PYTHON=python3.11 ...)")'
	$(PYTHON) -m venv $(VENV)
	-@$(PIP) install --quiet --upgrade pip

# CPU torch first where there is no CUDA: an unpinned torch would pull a multi-GB CUDA build. With CUDA the
# project's own requirement brings the default (CUDA) build. $(1): the extras; $(2): the stamp's slug.
define install
	@if command -v nvidia-smi >/dev/null 2>&1 && nvidia-smi -L >/dev/null 2>&1; then \
	  echo "CUDA found: torch comes with the project's requirements"; \
	elif [ -n "$(TORCH)" ]; then \
	  echo "no CUDA: installing $(TORCH) (CPU build) first"; \
	  $(PIP) install --quiet $(TORCH_PIP_FLAGS) '$(TORCH)' || exit 1; \
	fi
	$(PIP) install --quiet -e '.$(if $(1),[$(1)])'
	$(if $(PIP_EXTRA),$(PIP) install --quiet $(PIP_EXTRA))
	@rm -f $(VENV)/.topobench-$(2)-[0-9]*
	@touch $@
endef

$(TEST_STAMP): | $(BIN)/python
	$(call install,$(EXTRAS),$(call slug,$(EXTRAS)))

ifneq ($(RUN_STAMP),$(TEST_STAMP))
$(RUN_STAMP): | $(BIN)/python
	$(call install,$(RUN_EXTRAS),$(call slug,$(RUN_EXTRAS)))
endif

clean-venv:
	rm -rf $(VENV)
