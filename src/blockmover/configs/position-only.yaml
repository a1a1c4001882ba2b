# Table 1 "Position Features Only": 3D coordinates, no corner/edge/stack features.
name: position-only
model:
  features: position
train:
  # Ours: 40 epochs, not full's 20. Coordinates alone start the block encoder almost
  # linear and it learns more slowly: on dev its best epochs were 11-18 of 20 (seeds 0-7) with
  # the mean still rising. Chosen on the scene-grouped k-fold inside train (4 folds, seed 0): 40
  # epochs against 20, source +1.4 points [-0.5, +3.1], target mean -0.075 [-0.144, -0.005]
  # (docs/fidelity.md).
  epochs: 40
