# Beyond the paper: the full model plus the levers that helped on dev and on the k-fold inside
# train (docs/best.md, where every candidate's numbers are). Each key is one lever;
# all are off in the paper's configs. `best` v1 (whose test numbers docs/best.md
# keeps) is this with train.synthetic=4 and train.synthetic_grammar=base.
name: best
model:
  relation_layers: 2  # blocks read the words and each other, with pairwise relations
  relational_features: true  # ranks along x and z, level, column height, top flag, centre
  exclude_source: true  # the reference is another block than the source
  block_offset: true  # each candidate reference has its own offset
loss:
  reference_weight: 1.0  # -log P(R in the blocks the target touches)
train:
  mirror: 0.5  # left/right mirror augmentation
  synthetic: 8  # templated instructions per train world
  synthetic_grammar: extended  # drawn from the larger grammar: rows, third, above/below, more words
