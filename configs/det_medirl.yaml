# det-MEDIRL in the paper's modified form: 2,000 reward iterations, each after 500 env steps of
# SAC on the relabelled reward and 16 fresh deterministic roll-outs (every env step counted).
defaults: base.yaml
env:
  scene: students001
train:
  algo: det_medirl
  iterations: 2000
  warmup_steps: 1000
  det_medirl_env_steps: 500
  log_every: 10
  checkpoint_every: 100
