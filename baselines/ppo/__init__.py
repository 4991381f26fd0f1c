"""The Stable-Baselines3 PPO baseline: a memory observation, training, and a ``Policy``.

PPO sees the task through ``SearchMemory``, which turns the raw per-step
observation into what the active-inference agent keeps in its belief: every view
seen so far, where it was seen, and which colour to find. Training replays the
``train`` view bank (memory speed), evaluates on ``dev`` scenes only, and writes a
run folder; ``PPOPolicy`` runs a saved model through the common ``envs.policy``
interface on the live task or on any view bank.

Command line (``tyro``; every option has ``--help``)::

    python -m baselines.ppo train                      # default config: 1 M steps, ~7 min on 1 thread
    python -m baselines.ppo train --seed 1 --total-timesteps 200000
    python -m baselines.ppo eval --checkpoint baselines/checkpoints/ppo_default.zip

A training run writes ``runs/PandaActiveSearch-v1__ppo__<seed>__<unix time>/``
with ``config.json``, ``command.txt``, ``eval.csv`` (dev evaluations),
``train_log.csv`` (one row per rollout), ``learning_curve.png``, TensorBoard
logs under ``tb/``, and ``model.zip`` with ``model.json`` beside it (what
``load_ppo`` reads).

Modules: ``memory`` (the observation), ``network`` (the SB3 policy class),
``policy`` (``PPOPolicy``, ``load_ppo``), ``evaluation`` (``evaluate_on_bank``),
``callbacks`` and ``train`` (``TrainConfig``, ``train``), ``cli`` (the command
line). Import from those modules: this package imports none of them, so running a
checkpoint (``policy``) does not load the training loop, and the provenance of an
episode (``analysis.run_provenance.policy_sources``, read from the imports) leaves it out.
``load_ppo`` rebuilds every object SB3 would unpickle, so no checkpoint needs a name here.
"""
