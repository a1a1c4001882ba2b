# Table 1 "Annealed Sampling Loss" / Table 2 "Sampling Model": REINFORCE with annealing.
name: sampling
loss:
  target: sampling
  anneal: true
