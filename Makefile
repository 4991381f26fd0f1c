# Every target sets up the environment it needs (scripts/setup.sh is idempotent).
PY := .venv/bin/python
SETUP := bash scripts/setup.sh

.PHONY: setup test test-all compare demo lint format typecheck bench banks train-model train-spatial-model train-ppo figures

setup:
	$(SETUP)

## The README's test command: fast tests with real rendering.
test:
	$(SETUP) && $(PY) -m pytest -m "not slow" -q

test-all:
	$(SETUP) && $(PY) -m pytest -q

## The README's main command: the comparison over the 30 validation scenes.
compare:
	$(SETUP) && $(PY) -m analysis.compare --out results/validation

demo:
	$(SETUP) && $(PY) -m envs.demo

banks:
	$(SETUP) && $(PY) -m envs.view_bank --split train --out data/banks/train.npz
	$(PY) -m envs.view_bank --split train-large --out data/banks/train_large.npz --chunk-size 100
	$(PY) -m envs.view_bank --split dev --out data/banks/dev.npz

lint:
	$(PY) -m ruff check envs aif baselines analysis tests benchmarks
	$(PY) -m ruff format --check envs aif baselines analysis tests benchmarks

format:
	$(PY) -m ruff format envs aif baselines analysis tests benchmarks
	$(PY) -m ruff check --fix envs aif baselines analysis tests benchmarks

typecheck:
	$(PY) -m mypy envs aif baselines analysis

bench:
	$(SETUP) && $(PY) benchmarks/render_speed.py

## Retrain the shipped generative models: gqn_paper (paper config, ~45 min), then stage 2
## (fine-tuned from it on train-large at tolerance 50, ~35 min), then gqn_default (stage 3:
## an autoencoding re-warm-up and GECO at tolerance 50, ~11 min); one thread each.
train-model:
	$(SETUP) && $(PY) -m aif.train --threads 1 --iterations 30000 --export aif/checkpoints/gqn_paper
	$(PY) -m aif.train --threads 1 --init-from aif/checkpoints/gqn_paper --iterations 24000 \
		--warmup-iterations 0 --train-split train-large --train-bank data/banks/train_large.npz \
		--tolerance-per-value 0.0040690104 --max-grad-norm 100000 --export runs/gqn_stage2
	$(PY) -m aif.train --threads 1 --init-from runs/gqn_stage2 --seed 1 --iterations 8000 \
		--warmup-iterations 3000 --train-split train-large --train-bank data/banks/train_large.npz \
		--tolerance-per-value 0.0040690104 --max-grad-norm 100000 --export aif/checkpoints/gqn_default

## Retrain the spatial-map model that aif uses (spatial_default): one command from scratch,
## 15-20 min on one thread (868 s and 1,211 s measured; see README, Training).
train-spatial-model:
	$(SETUP) && $(PY) -m aif.train --threads 1 --seed 0 --iterations 10000 --warmup-iterations 3000 \
		--train-split train-large --train-bank data/banks/train_large.npz \
		--tolerance-per-value 0.0028483073 --max-grad-norm 100000 \
		--model.architecture spatial --model.map-rows 5 --model.map-cols 5 --model.cell-dim 8 \
		--model.latent-dim 200 --export aif/checkpoints/spatial_default

## Retrain the shipped PPO model (writes a run folder under runs/).
train-ppo:
	$(SETUP) && $(PY) -m baselines.ppo train

figures:
	$(SETUP) && $(PY) -m analysis.figures --agent aif-explore --out results/fig3
	$(PY) -m analysis.figures --agent aif --out results/fig4
