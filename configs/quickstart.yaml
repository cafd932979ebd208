# A ReplayIRL run that trains in a few minutes on a 2-core laptop.
defaults: replayirl.yaml
sac:
  batch_size: 256
train:
  iterations: 15000
  warmup_steps: 1000
  log_every: 500
  checkpoint_every: 15000
