# Table 1 "Annealed Sampling Loss" / Table 2 "Sampling Model": REINFORCE with annealing.
name: sampling
loss:
  target: sampling
  anneal: true
  # Ours: the target is read out as E[R] + mu_o, not r* + mu_o; the paper leaves the
  # read-out of its sampling numbers open. Chosen on the scene-grouped k-fold inside train: the
  # same weights (4 folds, seed 0) read out by expectation give a target mean 0.21 lower, 95%
  # interval [-0.24, -0.17] (docs/fidelity.md). `Result.reference` still names
  # the one most probable reference block.
  readout: expectation
train:
  epochs: 24  # 8 expectation + 10 annealing stages + 6 at N = 1, where the epoch is chosen
