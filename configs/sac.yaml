# SAC with the paper's hand-crafted reward (Eq. 1-3): 4e5 iterations, each one SAC update after one
# step of 8 envs (as configs/replayirl.yaml, so both learn from the same data per update).
defaults: base.yaml
env:
  scene: students001
sac:
  policy_average: 0.9998  # as configs/replayirl.yaml: the averaged policy is the one evaluated
train:
  algo: sac_handcrafted
  num_envs: 8
  sac_every: 8
  iterations: 400000
  warmup_steps: 1000
  log_every: 1000
  checkpoint_every: 20000
