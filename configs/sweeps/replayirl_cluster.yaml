# ReplayIRL on a Ray cluster: each trial runs the actor-learner runtime (its own rollout workers,
# SAC learner and reward learner in one placement group) and is judged by its success rate on 64
# held-out zara pedestrians, measured at every logging step. Submit with `ray job submit` (docs/sweeps.md).
base: ../replayirl.yaml
overrides:
  train.iterations: 30000
  train.log_every: 2000
  train.checkpoint_every: 10000
space:
  irl.lr: {loguniform: [3.0e-5, 1.0e-3]}
  irl.sigma_t: {uniform: [0.02, 0.2]}
  train.reward_every: {choice: [1, 3, 5]}
  sac.batch_size: {grid: [256, 512]}
metric: validation_success
mode: max
num_samples: 4
max_concurrent: 8
scheduler: {type: asha, grace_period: 5, reduction_factor: 2}
trial: {mode: actors}
validation: {scene: zara, num_pedestrians: 64}
storage: sweeps
