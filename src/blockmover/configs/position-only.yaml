# Table 1 "Position Features Only": 3D coordinates, no corner/edge/stack features.
name: position-only
model:
  features: position
