# ReplayIRL's reward-learning knobs on a 2-core laptop: 8 short serial trials, 2 at a time, ASHA
# stops the weak ones early. Minimises the feature RMSE between expert and replay states.
#   distributed-irl sweep --config configs/sweeps/replayirl_laptop.yaml [--resume]
base: ../quickstart.yaml
overrides:
  train.iterations: 3000
  train.log_every: 250
  train.checkpoint_every: 1000
space:
  irl.lr: {loguniform: [1.0e-5, 1.0e-3]}
  irl.sigma_t: {uniform: [0.02, 0.2]}
  train.reward_every: {choice: [1, 3, 5]}
metric: feature_rmse
mode: min
num_samples: 8
max_concurrent: 2
scheduler: {type: asha, grace_period: 4, reduction_factor: 2}
trial: {mode: serial, cpus: 1}
