# Table 1 "Non-Joint Training": separate source and target models (no shared parameters).
name: non-joint
model:
  joint: false
