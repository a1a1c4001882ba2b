# Table 2 "End-to-End FFN" (Bisk et al. 2016): one-hot words, ReLU 256, slot + direction heads.
# Two towers (source position, target position), squared-error losses, no noise, no weight decay,
# dropout 0.5, the epoch picked by the dev loss. See model/baselines.py.
# Ours: batches of 128 and 10 epochs (the original: 100). The one-hot layer has ~20M weights per
# tower, so Adam's dense update dominates a step and larger batches make fewer of them; the dev
# loss is lowest after the first epoch or two (docs/results.md), so more epochs
# would only cost time.
name: bisk-ffn
model:
  kind: bisk-ffn
  hidden_dim: 256
  dropout: 0.5
loss:
  source: position
  source_weight: 1.0  # the two towers' losses simply add
train:
  epochs: 10
  batch_size: 128
  selection: dev_loss
  local_noise: 0
  global_noise: 0
  weight_decay: 0
