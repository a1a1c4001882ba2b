# Table 1 footnote: the plain one-sample sampling loss, no annealing.
name: sampling-vanilla
loss:
  target: sampling
  anneal: false
train:
  epochs: 24  # as long as the annealed sampling model
