# Every target sets up the environment it needs (scripts/setup.sh is idempotent).
PY := .venv/bin/python
SETUP := bash scripts/setup.sh

.PHONY: setup test test-all compare compare-live compare-levels demo demo-levels lint format typecheck bench banks banks-levels train-model train-spatial-model train-ppo train-levels train-seeds seeds-test heldout report figures tables

LEVELS := lookalike large zoom
setup:
	$(SETUP)

## The README's test command: fast tests with real rendering.
test:
	$(SETUP) && $(PY) -m pytest -m "not slow" -q -n 2 --dist loadfile --durations 15

test-all:
	$(SETUP) && $(PY) -m pytest -q

## The README's main command: the comparison over the 30 validation scenes, from the view
## bank of the renderer's own views (rendered on first use; the same episodes as live).
compare:
	$(SETUP) && $(PY) -m analysis.compare --backend bank --out results/validation

## The same comparison rendering every view live -> results/validation_live/.
compare-live:
	$(SETUP) && $(PY) -m analysis.compare --out results/validation_live

## Every task level's comparison on its 30 validation scenes -> results/<level>/validation/.
compare-levels:
	$(SETUP) && for l in $(LEVELS); do $(PY) -m analysis.compare --level $$l || exit 1; done

demo:
	$(SETUP) && $(PY) -m envs.demo

## One scene's views on every level (docs/levels_<level>.png).
demo-levels:
	$(SETUP) && for l in paper $(LEVELS); do \
		$(PY) -m envs.demo --level $$l --scene-seed 10003 --out docs/levels_$$l.png || exit 1; done

banks:
	$(SETUP) && $(PY) -m envs.view_bank --split train --out data/banks/train.npz
	$(PY) -m envs.view_bank --split train-large --out data/banks/train_large.npz --chunk-size 100
	$(PY) -m envs.view_bank --split dev --out data/banks/dev.npz
	$(PY) -m envs.view_bank --split select --out data/banks/select.npz
	$(PY) -m envs.view_bank --split test --out data/banks/test.npz

## View banks of the task levels (data/banks/<level>/): dev, select and validation for every level,
## train for PPO, and the map model's training scenes (train-large).
banks-levels:
	$(SETUP) && for l in $(LEVELS); do for s in dev select validation; do \
		$(PY) -m envs.view_bank --level $$l --split $$s || exit 1; done; done
	for l in lookalike large; do $(PY) -m envs.view_bank --level $$l --split train || exit 1; done
	for l in $(LEVELS); do $(PY) -m envs.view_bank --level $$l --split train-large \
		--chunk-size 100 || exit 1; done

## Retrain every level's learned agents (aif's map model, PPO and MaskablePPO;
## analysis/recipes.toml) and ship them under <checkpoints>/<level>/, as Ray tasks.
train-levels: banks-levels
	$(PY) -m analysis.sweep train --levels lookalike large zoom --agents aif ppo ppo-mask \
		--training-seeds 0 --retrain --ship

## The multi-seed checkpoints: training seeds 1-4 of aif's map model, ppo and ppo-lstm on every
## level (seed 0 is the default; shipped seeds are skipped), as Ray tasks, one CPU each.
train-seeds:
	$(SETUP) && $(PY) -m analysis.sweep train --levels paper $(LEVELS) --agents aif ppo ppo-lstm \
		--training-seeds 1-4 --ship

## The learned agents over their shipped training seeds on every level's 300 test scenes
## (seed 0 checked against its held-out record), then docs/results/seeds/ and the README's table.
seeds-test:
	$(SETUP) && $(PY) -m analysis.sweep --levels paper $(LEVELS) --agents aif ppo ppo-lstm \
		--training-seeds 0-4 --scene-seeds test --out results/sweeps/seeds
	$(PY) -m analysis.training_seeds --sweeps results/sweeps/seeds
	$(MAKE) tables

## Every agent on every level's 300 test scenes (view banks, default checkpoints), then the
## tables under docs/results/ (analysis.heldout) and every generated table (make tables).
## The stochastic agents (registry: stochastic) run policy seeds 1 and 2 as well; the tables are
## rebuilt from the shipped records with these sweeps' runs replacing theirs (tests/test_recipes.py
## checks both lists against the registry).
HELDOUT_AGENTS := aif aif-gqn aif-no-memory aif-paper aif-explore aif-pymdp ppo ppo-mask ppo-lstm \
	random grid heuristic heuristic-template bayes oracle
STOCHASTIC_AGENTS := aif aif-gqn aif-no-memory aif-paper aif-explore ppo-lstm random
heldout:
	$(SETUP) && $(PY) -m analysis.sweep --levels paper $(LEVELS) --training-seeds 0 --scene-seeds test \
		--agents $(HELDOUT_AGENTS) --out results/sweeps/test
	for p in 1 2; do $(PY) -m analysis.sweep --levels paper $(LEVELS) --training-seeds 0 \
		--scene-seeds test --agents $(STOCHASTIC_AGENTS) --policy-seed $$p \
		--out results/sweeps/test_policy$$p || exit 1; done
	$(PY) -m analysis.heldout --records docs/results/records --sweeps results/sweeps/test \
		results/sweeps/test_policy1 results/sweeps/test_policy2
	$(MAKE) tables

## One static HTML page of every result record (docs/results/records, results/) -> results/report/index.html
report:
	$(SETUP) && $(PY) -m analysis.report

lint:
	$(PY) -m ruff check envs aif baselines analysis tests benchmarks
	$(PY) -m ruff format --check envs aif baselines analysis tests benchmarks

format:
	$(PY) -m ruff format envs aif baselines analysis tests benchmarks
	$(PY) -m ruff check --fix envs aif baselines analysis tests benchmarks

typecheck:
	$(PY) -m mypy envs aif baselines analysis

## The generated tables: the README's and docs/results.md's (analysis.tables; the agent
## table from analysis/agent_entries.py), the shipped checkpoints' training table
## (docs/results/checkpoints.md) and the expected regret by phase
## (docs/results/seeds/regret_phases.md); tests fail while they are out of date.
tables:
	$(PY) -m analysis.tables
	$(PY) -m analysis.checkpoints
	$(PY) -m analysis.regret_phases --no-progress

bench:
	$(SETUP) && $(PY) benchmarks/render_speed.py

## Retrain the shipped generative models: gqn_paper (paper config, ~45 min), then stage 2
## (fine-tuned from it on train-large at tolerance 50, ~35 min), then gqn_default (stage 3:
## an autoencoding re-warm-up and GECO at tolerance 50, ~11 min); one thread each.
train-model:
	$(SETUP) && $(PY) -m aif.train --preset gqn-paper
	$(PY) -m aif.train --preset gqn-stage2
	$(PY) -m aif.train --preset gqn-default

## Retrain the spatial-map model that aif uses (spatial_default): one command from scratch,
## about 20 min on one thread (868 s and 1,211 s measured; see README, Training).
train-spatial-model:
	$(SETUP) && $(PY) -m analysis.sweep train --agents aif --training-seeds 0 --retrain --ship \
		--engine local

## Retrain and ship the PPO models: ppo and the sb3-contrib peers ppo-mask and ppo-lstm, as
## parallel Ray tasks (then regenerate their golden steps on purpose: analysis.golden).
train-ppo:
	$(SETUP) && $(PY) -m analysis.sweep train --agents ppo ppo-mask ppo-lstm --training-seeds 0 \
		--retrain --ship

figures:
	$(SETUP) && $(PY) -m analysis.figures --agent aif-explore --out results/fig3
	$(PY) -m analysis.figures --agent aif --out results/fig4
