# Two targets a newcomer needs: `make demo` (install + run the shipped pipeline) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench report reproduce install clean

$(STAMP): requirements.txt
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r requirements.txt
	touch $(STAMP)

install: $(STAMP)

demo: $(STAMP)
	$(BIN)/python demo.py

test: $(STAMP)
	$(BIN)/python -m pytest -q tests

bench: $(STAMP)
	$(BIN)/python bench/bench_env.py
	$(BIN)/python bench/bench_ppo.py

clean:
	rm -rf $(VENV)

report: $(STAMP)
	$(BIN)/python report.py

reproduce: $(STAMP)
	$(BIN)/python dijkstra_planner.py --env ant_trap
	$(BIN)/python dijkstra_planner.py --env ant_maze
	$(BIN)/python eval_corrected.py --plan results/plan_ant_trap.json
	$(BIN)/python eval_corrected.py --plan results/plan_ant_maze.json --num-evals 3
	$(BIN)/python report.py
