# SAC with the paper's hand-crafted reward (Eq. 1-3): 4e5 iterations.
defaults: base.yaml
env:
  scene: students001
train:
  algo: sac_handcrafted
  iterations: 400000
  warmup_steps: 1000
  log_every: 1000
  checkpoint_every: 20000
