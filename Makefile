# terrashade: `make run` shades the bundled demo DEM, renders a clip of the Cone Man scene and serves the DEM, `make test` runs the test suite
# (in random order, without the long accuracy studies: `make test-slow` runs those).
# Both create .venv on first use and reinstall when pyproject.toml changes.
PYTHON ?= python3
VENV   ?= .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed
OUT    ?= out

.PHONY: all run test test-slow bench lint tables clean gallery clients soak

all: test

$(STAMP): pyproject.toml
	$(PYTHON) -m venv $(VENV)
	$(BIN)/python -m pip install --quiet --upgrade pip
	$(BIN)/python -m pip install --quiet -e ".[dev]"
	@touch $@

run: $(STAMP)
	@mkdir -p $(OUT)
	$(BIN)/terrashade devices
	$(BIN)/terrashade shade --demo -o $(OUT)/sierra_svf.tif --product svf
	$(BIN)/terrashade shade --demo -o $(OUT)/sierra_shaded.png --product shaded --datetime 2026-12-13T10:00-08:00
	$(BIN)/terrashade ingest --demo --store $(OUT)/tiles.sqlite --layer sierra --zooms 10-12
	$(BIN)/terrashade tiles --store $(OUT)/tiles.sqlite --layer sierra -o $(OUT)/sierra_shaded.pmtiles -q \
		--datetime 2026-12-13T10:00-08:00
	$(BIN)/terrashade export --store $(OUT)/tiles.sqlite --layer sierra -o $(OUT)/sierra_dem.pmtiles
	$(BIN)/terrashade render --showcase cone-man -o $(OUT)/cone-man.mp4 --size 640x360 --frames 0:47 \
		--workdir $(OUT)/cone-man --albedo 0.3,0.38,0.22
	$(BIN)/terrashade serve --store $(OUT)/tiles.sqlite

test: $(STAMP)
	$(BIN)/python -m pytest

test-slow: $(STAMP)
	$(BIN)/python -m pytest -m slow

bench: $(STAMP)
	$(BIN)/python tests/benchmarks/bench_sh.py
	$(BIN)/python tests/benchmarks/bench_shade.py
	$(BIN)/python tests/benchmarks/bench_tiles.py
	$(BIN)/python tests/benchmarks/bench_service.py
	$(BIN)/python tests/benchmarks/bench_batch.py
	$(BIN)/python tests/benchmarks/bench_render.py
	$(BIN)/python tests/benchmarks/bench_exact.py

gallery: $(STAMP)  # the README's pictures, from the demo DEM (docs/images/*.webp)
	$(BIN)/python docs/gallery.py

clients: $(STAMP)  # the client guide's pictures: viewer, MapLibre, Cesium, GDAL's WMTS (docs/images/client-*.webp)
	$(BIN)/python docs/clients.py

soak: $(STAMP)  # 30 minutes of mixed and hostile load against one server (docs/operations.md)
	$(BIN)/python tests/benchmarks/soak.py --minutes 30

MYPY_TREE := build/mypy/terrashade

lint: $(STAMP)
	$(BIN)/ruff check .
	@# mypy follows no import hook: it reads the one import name through a tree of links to the folders
	@mkdir -p $(MYPY_TREE) && for d in compute tiles service; do ln -sfn ../../../$$d $(MYPY_TREE)/$$d; done
	MYPYPATH=build/mypy $(BIN)/mypy
	$(BIN)/python -m terrashade.compute.runtime.tables --check

tables: $(STAMP)
	$(BIN)/python -m terrashade.compute.runtime.tables

clean:
	rm -rf $(VENV) $(OUT) .pytest_cache .ruff_cache .hypothesis
