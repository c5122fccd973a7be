# Two targets a newcomer needs: `make demo` (install + run the shipped pipeline) and `make test`.
PY ?= python3
VENV := .venv
BIN := $(VENV)/bin
STAMP := $(VENV)/.installed

.PHONY: demo test bench report reproduce baselines analysis policy install clean

$(STAMP): requirements.txt pyproject.toml
	$(PY) -m venv $(VENV)
	$(BIN)/pip install -q -r requirements.txt
	$(BIN)/pip install -q -e . --no-deps   # the repository's modules importable from anywhere (bench/, tests/)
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

# the policy's training recipe from scratch (policy_recipe.py: 100M env steps in two stages); stopped, the
# same command resumes where it stopped; the result is runs/policy_walls/policy.safetensors
policy: $(STAMP)
	$(BIN)/python policy_recipe.py

report: $(STAMP)
	$(BIN)/python report.py

reproduce: $(STAMP)
	$(BIN)/python dijkstra_planner.py --env ant_trap --recipe trap --out results/plan_ant_trap.json   # 3 starts x the ant's 8 symmetries x 2 corner tolerances, chosen by walks and a runoff, after a hazard round (planner/recipes.py)
	$(BIN)/python dijkstra_planner.py --env ant_maze --recipe maze --out results/plan_ant_maze.json   # one frame; rows and columns rather than diagonals, turns priced, one hazard round (planner/recipes.py)
	$(BIN)/python eval_corrected.py --plan results/plan_ant_trap.json --out results/corrected_metrics.json --episodes-out results/corrected_episodes_ant_trap.npz
	$(BIN)/python eval_corrected.py --plan results/plan_ant_maze.json --out results/corrected_metrics.json --num-evals 50 --recipe maze --hold-clearance 0.75 --episodes-out results/corrected_episodes_ant_maze.npz   # 2-2.5 h on 2 cores; stopped, the same line with --resume goes on from its journal. An ant standing still on its way for 2 s acts with the policy's samples until it moves; the committed row also held the 28 cells within 0.75 m of a wall 0.75 m off it, read from the wall map (--hold-clearance; the recipe no longer does)
	$(BIN)/python dijkstra_planner.py --env ant_trap --recipe paper --out results/plan_ant_trap_paper.json   # the paper's rule, each probe within T
	$(BIN)/python dijkstra_planner.py --env ant_trap --recipe paper_episode --out results/plan_ant_trap_paper_episode.json   # the paper's rule, the whole path within the episode
	for r in paper paper_episode; do $(BIN)/python eval_corrected.py --plan results/plan_ant_trap_$$r.json --out results/corrected_metrics.json --figures runs; done
	$(BIN)/python report.py

# the baselines' rows of results/corrected_metrics.md, with the budgets stated in README (about 4 h on 2 cores)
baselines: $(STAMP)
	$(BIN)/python baselines/map_elites.py --env ant_trap --total-env-steps 50000000   # its full budget (46 min)
	$(BIN)/python baselines/pga_me.py --env ant_trap --total-env-steps 5000000 --batch-size 128 --num-pg 64 --critic-steps 100 --pg-steps 10 --pg-batch 64 --activation tanh   # the table's row: below QDax's settings (the defaults)
	$(BIN)/python baselines/dcg_me.py --env ant_trap --total-env-steps 10000000   # its budget (39 min)
	$(BIN)/python baselines/qdpg.py --env ant_trap --total-env-steps 10000000   # its budget (85 min)
	$(BIN)/python baselines/random_policies.py --env ant_trap --total-env-steps 2000000   # the floor of the 2M learning check (11 min)
	$(BIN)/python baselines/map_elites.py --env ant_maze --total-env-steps 5000000 --batch-size 64 --init-batch 128
	$(BIN)/python baselines/pga_me.py --env ant_maze --total-env-steps 2500000 --batch-size 64 --num-pg 32 --init-batch 128 --critic-steps 100 --pg-steps 10 --pg-batch 64 --activation tanh
	for a in map_elites_ant_trap_0/archive pga_me_ant_trap_0/archive dcg_me_ant_trap_0/archive dcg_me_ant_trap_0/policy_archive qdpg_ant_trap_0/archive random_policies_ant_trap_0/archive; do $(BIN)/python eval_corrected.py --archive runs/$$a.safetensors --out results/corrected_metrics.json; done
	$(BIN)/python bench/budget_curves.py --env ant_trap --runs runs/map_elites_ant_trap_0 runs/pga_me_ant_trap_0 runs/dcg_me_ant_trap_0 runs/qdpg_ant_trap_0 runs/random_policies_ant_trap_0
	for r in map_elites_ant_maze_0 pga_me_ant_maze_0; do $(BIN)/python eval_corrected.py --archive runs/$$r/archive.safetensors --num-evals 3 --out results/corrected_metrics.json; done

# what each method spent on its archive (results/search_cost.*, from the committed results/baselines/), the new mazes
# mapped by re-planning only (results/generalization.*, results/plan_<maze>.png; about 6 min on 2 cores) and the
# videos (results/video_<env>.webp; about 3 min each)
analysis: $(STAMP)
	$(BIN)/python bench/search_cost.py --runs results/baselines/*_0
	$(BIN)/python bench/generalization.py
	for e in ant_trap ant_maze; do MUJOCO_GL=egl $(BIN)/python render.py --plan results/plan_$$e.json; done
