# rl-baselines3-zoo hyperparameters for the suite's tasks (PPO), the same as the suite's own
# `python -m baselines.ppo train` (baselines/ppo/train.py TrainConfig defaults):
#
#   python -m rl_zoo3.train --algo ppo --env PandaActiveSearchBank-v1 --gym-packages envs \
#       --conf-file baselines/zoo/ppo.yml --seed 0
#   python -m rl_zoo3.enjoy --algo ppo --env PandaActiveSearchBank-v1 --gym-packages envs \
#       --folder logs --exp-id 1 --env-kwargs bank:"'data/banks/dev.npz'" -n 200 --deterministic \
#       --no-render    # the bank env does not render; the live one needs a display
#   python -m analysis.compare --agents zoo --zoo-model logs/ppo/PandaActiveSearchBank-v1_1/PandaActiveSearchBank-v1.zip
#
# The bank env replays pre-rendered views (make banks); another level's bank
# (data/banks/<level>/train.npz) trains on that level: --env-kwargs bank:"'PATH'".
# The live task (PandaActiveSearch-v1) takes the same entry, about 20x slower per step.
PandaActiveSearchBank-v1: &search
  env_kwargs:
    bank: data/banks/train.npz
  env_wrapper:
    - baselines.ppo.memory.SearchMemory          # the memory canvas ppo sees
    - baselines.ppo.train.ScaleReward:           # -1 per step, scaled by 0.1 for the value loss
        scale: 0.1
  policy: baselines.ppo.network.GridActorCriticPolicy   # canvas CNN, per-cell action head
  n_envs: 32
  n_timesteps: !!float 1e6
  n_steps: 64
  batch_size: 512
  n_epochs: 4
  learning_rate: !!float 3e-4
  gamma: 0.99
  gae_lambda: 0.95
  clip_range: 0.2
  ent_coef: 0.01
  vf_coef: 0.5
  max_grad_norm: 0.5

PandaActiveSearch-v1:
  <<: *search
  env_kwargs: {}
