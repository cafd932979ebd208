# det-MEDIRL in the paper's modified form: 2,000 reward iterations, each after 500 SAC updates on the
# relabelled reward (4,000 env steps of 8 envs, the data per update of configs/replayirl.yaml) and
# 16 fresh deterministic roll-outs (every env step counted).
# The reward net is det-MEDIRL's own (as in Konar et al.'s published code, docs/paper_notes.md): a tanh
# head and lr 1e-3. The linear head at 1e-4 of ReplayIRL did not move its feature RMSE in 20
# iterations (docs/results/ablations/).
defaults: base.yaml
env:
  scene: students001
sac:
  policy_average: 0.9998  # as configs/replayirl.yaml: the averaged policy is the one evaluated
irl:
  output: tanh
  lr: 1.0e-3
  absorbing: false
train:
  algo: det_medirl
  iterations: 2000
  warmup_steps: 1000
  num_envs: 8
  sac_every: 8
  det_medirl_env_steps: 4000
  log_every: 10
  checkpoint_every: 100
