# Table 1 footnote: the plain one-sample sampling loss, no annealing.
name: sampling-vanilla
loss:
  target: sampling
  anneal: false
  # The annealed model's read-out (sampling.yaml), so that the footnote's comparison
  # differs in the annealing alone.
  readout: expectation
train:
  epochs: 24  # as long as the annealed sampling model
