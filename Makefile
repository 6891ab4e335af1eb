# One-command entry points. `make demo` and `make test` install first when needed.
PYTHON ?= python3
VENV   := .venv
BIN    := $(VENV)/bin
STAMP  := $(VENV)/.installed

.PHONY: install demo test test-fast bench bench-learn bench-table3 gpu-check docs clean

install: $(STAMP)

$(STAMP): pyproject.toml
	@$(PYTHON) simscatter/render/llvm.py --install-if-missing
	$(PYTHON) -m venv $(VENV)
	$(BIN)/pip install --quiet --upgrade pip
	$(BIN)/pip install --quiet -e '.[test,plot,distributed,learn]'
	@touch $(STAMP)

demo: $(STAMP)
	$(BIN)/simscatter info
	$(BIN)/simscatter render --scene scenes/mus_polar3d.toml --dose-ml 30 --sheet --out demo-out

test: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q

# the fast lane while editing code: everything but the tests marked slow (pyproject.toml), < 2 min on 2 cores
test-fast: $(STAMP)
	$(BIN)/python -m pytest -n 2 -q -m "not slow"

bench: $(STAMP)
	$(BIN)/python -m simscatter.bench
	$(BIN)/python -m simscatter.bench --sweep
	$(BIN)/python -m simscatter.bench --integrator --width 128 --height 107 --spp 64 --seeds 8
	$(BIN)/python -m simscatter.bench --series --width 128 --height 107 --spp 64 --seeds 4 --strip-rows 16
	$(BIN)/python -m simscatter.bench --quality
	$(BIN)/python -m simscatter.bench --pretrain
	$(BIN)/python -m simscatter.bench --object-view
	$(BIN)/python -m simscatter.bench --calibration

# The learning benchmark (BENCHMARKS.md "Learning"): renders its data, trains and scores the baseline U-Net,
# ~70 min on 2 cores; rerun to resume
bench-learn: $(STAMP)
	$(BIN)/python -m simscatter.bench --learn --out out/bench-learn

# Table III's raw scores and DCP / Retinex margins against the rig's assumptions, one at a time
# (BENCHMARKS.md "Table III: what moves the margins"); ~40 min on 2 shared cores, 26 of them the
# 1224x1024 frame; rerun to resume
bench-table3: $(STAMP)
	$(BIN)/python -m simscatter.bench --table3-sensitivity --match-raw --out out/bench-table3

# One prepared check of the chosen variant (CUDA on a GPU, else LLVM; SIMSCATTER_VARIANT overrides): the
# integrator's tests, region means against stored LLVM values, no recompile on a second capture, the
# integrator benchmark at 30 ml, one full-size capture timed; JSON + Markdown in out/gpu-check/. <= 8 min on
# a GPU; 17-27 min on 2 shared CPU cores (`python -m simscatter.bench.gpu_check --quick`: ~1 min)
gpu-check: $(STAMP)
	$(BIN)/python -m simscatter.bench.gpu_check

# The key tables in docs/ (scene keys, .mat keys, sidecar) regenerated from the code that defines them
# (simscatter/_docs.py); refuses a key the code writes without its row, or a row without its key
docs: $(STAMP)
	$(BIN)/python -m simscatter._docs

clean:
	rm -rf $(VENV) demo-out build *.egg-info

.PHONY: validate
# The physics validation report (Eq. 1, Beer-Lambert, Malus, Schechner-Karpel) into docs/validation/ (~20-30 min on 2 cores)
validate: $(STAMP)
	$(BIN)/simscatter validate --scene scenes/mus_polar3d.toml --out docs/validation
