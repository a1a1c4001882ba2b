# Table 1 footnote: the plain one-sample sampling loss, no annealing.
name: sampling-vanilla
loss:
  target: sampling
  anneal: false
