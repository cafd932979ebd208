# ReplayIRL at the paper's budget: 1.3e5 iterations on students001, each one SAC update (batch 512)
# after one step of 8 envs side by side, a reward update every 3 iterations, 16 + 16 episodes per
# reward update. The paper's Algorithm 1 steps one env per iteration; 8 give the same updates 8x the
# data and halve the collisions (docs/results/ablations/); configs/replayirl_literal.yaml has 1.
defaults: base.yaml
env:
  scene: students001
sac:
  policy_average: 0.9998  # evaluate the moving average of the policy's weights, not the last update's (the last cycles)
train:
  algo: replay_irl
  iterations: 130000
  warmup_steps: 1000
  num_envs: 8
  sac_every: 8      # env steps per SAC update: one per iteration
  reward_every: 24  # env steps per reward update: one per 3 iterations
  log_every: 500
  checkpoint_every: 10000
