# Table 2 "End-to-End FFN" (Bisk et al. 2016): one-hot words, ReLU 256, slot + direction heads.
# Two towers (source position, target position), squared-error losses, no noise, no weight decay,
# dropout 0.5, 100 epochs, the epoch picked by the dev loss. See baselines.py.
name: bisk-ffn
model:
  kind: bisk-ffn
  hidden_dim: 256
  dropout: 0.5
loss:
  source: position
  source_weight: 1.0  # the two towers' losses simply add
train:
  epochs: 100
  selection: dev_loss
  local_noise: 0
  global_noise: 0
  weight_decay: 0
