# rl-baselines3-zoo hyperparameters for the suite's tasks (sb3-contrib RecurrentPPO), the same
# as the suite's own `python -m baselines.ppo train --algorithm ppo-lstm`
# (baselines/ppo/train.py TrainConfig defaults; network: baselines.ppo.variants.TaskViewLstmPolicy):
#
#   python -m rl_zoo3.train --algo ppo_lstm --env PandaActiveSearchBank-v1 --gym-packages envs \
#       --conf-file baselines/zoo/ppo_lstm.yml --seed 0
#   python -m rl_zoo3.enjoy --algo ppo_lstm --env PandaActiveSearchBank-v1 --gym-packages envs \
#       --folder logs --exp-id 1 --env-kwargs bank:"'data/banks/dev.npz'" -n 200 --deterministic \
#       --no-render    # the bank env does not render; the live one needs a display
#   python -m analysis.compare --agents zoo \
#       --zoo-model logs/ppo_lstm/PandaActiveSearchBank-v1_1/PandaActiveSearchBank-v1.zip
#
# It sees the task's own per-step observation (TaskViewObservation: the latest view at 8 x 8 px,
# its pose, the target colour) and no memory canvas. MaskablePPO has no rl-zoo entry (rl-zoo
# 2.9's algorithms: a2c ars crossq ddpg dqn ppo ppo_lstm qrdqn sac td3 tqc trpo): train
# ppo-mask with `python -m baselines.ppo train --algorithm ppo-mask`.
PandaActiveSearchBank-v1: &search
  env_kwargs:
    bank: data/banks/train.npz
  env_wrapper:
    - baselines.ppo.variants.TaskViewObservation   # the latest view, its pose, the target
    - baselines.ppo.train.ScaleReward:             # -1 per step, scaled by 0.1 for the value loss
        scale: 0.1
  policy: baselines.ppo.variants.TaskViewLstmPolicy  # view MLP, LSTM, per-pose logits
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
