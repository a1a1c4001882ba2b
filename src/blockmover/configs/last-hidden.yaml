# Table 1 "Last Hidden State Attention": full model with c_i^T W_A h_m attention.
name: last-hidden
model:
  attention: last-hidden
  # The paper's equation as written: the source scores c_i^T W_A h_m with the bare
  # h_m, the reference one linear context W_R h_m + b_R, the offset MLP reads h_m. Chosen on the
  # 4-fold k-fold inside train, seed 0: 43.5% / 3.33 against the per-role tanh's 42.4% / 3.29
  # (+1.1 [-1.2, +3.3] points, +0.04 [-0.03, +0.11]), a tie, which the rule written before the
  # runs gives to the paper's equation (docs/deviations.md).
  last_hidden_context: paper
train:
  # Ours: 40 epochs, not full's 20. One 256-unit state feeds every role and learns
  # more slowly: on dev its best epochs were 12-19 of 20 (seeds 0-7), the mean still rising.
  # Chosen on the scene-grouped k-fold inside train (4 folds, seed 0): 40 epochs against 20,
  # source +2.6 points [+0.8, +4.5], target mean -0.02 [-0.08, +0.04] (docs/fidelity.md).
  epochs: 40
