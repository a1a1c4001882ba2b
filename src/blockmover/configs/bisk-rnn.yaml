# Table 2 "End-to-End RNN" (Bisk et al. 2016): embedding 256, LSTM 256, slot + direction heads.
# Two towers (source position, target position), squared-error losses, clipping 5 on the LSTM,
# no noise, no weight decay, dropout 0.5, 40 epochs, the epoch picked by the dev loss.
name: bisk-rnn
model:
  kind: bisk-rnn
  embedding_dim: 256
  hidden_dim: 256
  dropout: 0.5
loss:
  source: position
  source_weight: 1.0  # the two towers' losses simply add
train:
  epochs: 40
  selection: dev_loss
  clip_norm: 5.0
  local_noise: 0
  global_noise: 0
  weight_decay: 0
