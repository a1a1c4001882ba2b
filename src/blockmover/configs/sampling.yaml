# Table 1 "Annealed Sampling Loss" / Table 2 "Sampling Model": REINFORCE with annealing.
name: sampling
loss:
  target: sampling
  anneal: true
train:
  epochs: 24  # 8 expectation + 10 annealing stages + 6 at N = 1, where the epoch is chosen
