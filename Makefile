# Every set-up step lives here: `make run` and `make test` work on a fresh machine.
PY ?= $(shell command -v python3.11 || command -v python3)
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed
APT_PACKAGES := libusb-1.0-0 libgomp1 chromium
SUDO := $(shell [ "$$(id -u)" = 0 ] || echo sudo)
MANIFEST ?= manifests/smoke.toml
OUT ?= out/smoke
PYTEST_ARGS ?=

.PHONY: setup system-deps run test lint docs bench fly clean

setup: system-deps $(STAMP)

system-deps:
	@missing=""; for p in $(APT_PACKAGES); do dpkg -s $$p >/dev/null 2>&1 || missing="$$missing $$p"; done; \
	if [ -n "$$missing" ]; then \
	  echo "installing system packages:$$missing"; \
	  $(SUDO) apt-get update -qq && DEBIAN_FRONTEND=noninteractive $(SUDO) apt-get install -y -qq --no-install-recommends $$missing; \
	fi

$(STAMP): pyproject.toml
	@$(PY) -c 'import sys; assert sys.version_info[:2] == (3, 11), sys.version' 2>/dev/null || { echo "need Python 3.11 (python3.11 on PATH, or make PY=/path/to/python3.11)"; exit 1; }
	[ -x $(BIN)/python ] || $(PY) -m venv $(VENV)
	$(BIN)/python -m pip install -q --upgrade pip
	$(BIN)/python -m pip install -q -e '.[dev,train,rl]'
	$(BIN)/python -c 'from datafactory.render import prepare_backend; prepare_backend("raster"); from datafactory.flights.scene import warm_up; warm_up()'  # compile the numba kernels once
	touch $(STAMP)

run: setup
	$(BIN)/datafactory run $(MANIFEST) --out $(OUT)

test: setup
	$(BIN)/python -m pytest $(PYTEST_ARGS)

lint: setup
	$(BIN)/ruff check datafactory tests
	$(BIN)/ruff format --check datafactory tests
	$(BIN)/mypy datafactory

docs: setup
	NO_MKDOCS_2_WARNING=1 $(BIN)/mkdocs build --strict  # the site in out/site/; a broken link fails

bench: setup
	$(BIN)/datafactory bench

# The built-in pilots and the shipped RGB explorer (models/explorer-lite0.safetensors).
fly: setup
	$(BIN)/datafactory fly manifests/flights-smoke.toml --out out/flights-smoke --policy teacher --policy nbv --policy random --policy forward --policy model:explorer-lite0

# The RGB explorer on ImageNet features (recipes/explorer-lite0, `datafactory experiment
# explorer-lite0`): 20,000 samples drawn like the flights' rooms, the depth stage on the
# ImageNet EfficientNet-Lite0 encoder the train extra ships, the pixel stage on its
# prediction (reading the encoder's features too), within the 90-minute budget on 2
# cores, then flown from RGB beside random and forward. models/explorer-lite0.safetensors
# is this recipe's OUT/model.safetensors, copied by hand when a better recipe lands.
# train-explorer-scratch is the same data with both nets from scratch (recipes/train-explorer).
# Re-running resumes or keeps what is done.
.PHONY: train-explorer train-explorer-scratch dagger
train-explorer: setup
	$(BIN)/datafactory run manifests/train-explorer-20k.toml --out out/train-explorer-20k --workers 2
	$(BIN)/datafactory train out/train-explorer-20k --out out/train-explorer-lite0-depth --config manifests/train-explorer-lite0.toml --resume
	$(BIN)/datafactory train out/train-explorer-20k --out out/train-explorer-lite0-model --config manifests/train-explorer-lite0-pixel.toml --resume
	$(BIN)/datafactory fly manifests/flights-smoke.toml --out out/flights-explorer-lite0 --policy random --policy forward --policy model:out/train-explorer-lite0-model/model.safetensors

train-explorer-scratch: setup
	$(BIN)/datafactory run manifests/train-explorer-20k.toml --out out/train-explorer-20k --workers 2
	$(BIN)/datafactory train out/train-explorer-20k --out out/train-explorer-20k-depth --config manifests/train-explorer-20k.toml --resume
	$(BIN)/datafactory train out/train-explorer-20k --out out/train-explorer-20k-model --config manifests/train-explorer-20k-pixel.toml --resume
	$(BIN)/datafactory fly manifests/flights-smoke.toml --out out/flights-explorer-20k --policy random --policy forward --policy model:out/train-explorer-20k-model/model.pt

# DAgger (recipes/dagger, `datafactory experiment dagger`): fly the train-explorer model in new scenes, label the states it flew
# into with the teacher, train both nets further on them and the original data, fly it.
dagger: setup
	$(BIN)/datafactory fly manifests/dagger-fly.toml --out out/dagger-fly --workers 2 --policy model:out/train-explorer-20k-model/model.pt
	$(BIN)/datafactory poses out/dagger-fly --out out/dagger-poses.npz
	$(BIN)/datafactory run manifests/dagger-data.toml --out out/dagger-data --workers 2
	$(BIN)/datafactory train out/train-explorer-20k --out out/dagger-depth --config manifests/dagger-depth.toml --resume
	$(BIN)/datafactory train out/train-explorer-20k --out out/dagger-model --config manifests/dagger-pixel.toml --resume
	$(BIN)/datafactory fly manifests/flights-smoke.toml --out out/flights-dagger --policy random --policy forward --policy model:out/dagger-model/model.pt

clean:
	rm -rf out .pytest_cache

# A headline result from its recipe (recipes/NAME/recipe.toml): `make experiment
# NAME=factory-bench` runs it, records recipes/NAME/results.json and renders BENCHMARKS.md
# again; `make benchmarks-md` only renders the page from the recorded results.
.PHONY: experiment benchmarks-md
experiment: setup
	@[ -n "$(NAME)" ] || { echo "give NAME=<recipe>; the recipes:"; $(BIN)/datafactory experiment --list; exit 2; }
	$(BIN)/datafactory experiment $(NAME)

benchmarks-md: setup
	$(BIN)/datafactory experiment --render
