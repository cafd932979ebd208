# ReplayIRL as in the paper: 1.3e5 iterations on students001 (one env step + one SAC update
# each, a reward update every 3), 16 + 16 episodes per reward update, SAC batch 512.
defaults: base.yaml
env:
  scene: students001
train:
  algo: replay_irl
  iterations: 130000
  warmup_steps: 1000
  sac_every: 1
  reward_every: 3
  log_every: 500
  checkpoint_every: 10000
