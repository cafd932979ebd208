# ReplayIRL read literally from the paper's text (its loss as written, docs/paper_notes.md): the current policy's
# log pi in the replay steps' logits, gamma^t inside the logit, no absorbing state, and lr decay
# 0.9999 after every update of every optimiser, one env step per iteration (Algorithm 1), and the last
# iterate's policy evaluated. configs/replayirl.yaml is what the ablations in
# docs/results/ablations/ chose instead; this preset keeps the literal reading runnable.
defaults: replayirl.yaml
sac:
  lr_decay: 0.9999
  policy_average: 0.0
irl:
  lr_decay: 0.9999
  gamma: 0.99
  density: current
  absorbing: false
  output: linear
train:
  num_envs: 1
  sac_every: 1
  reward_every: 3
