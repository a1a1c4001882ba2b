# Beyond the paper: the labeled task on its own (digit and logo blocks; docs/labeled.md). best's
# model and levers, trained on every labeled training sentence each epoch and chosen on labeled
# dev; what the shipped weights read labeled worlds with. Each key is one lever.
name: labeled
model:
  relation_layers: 2  # blocks read the words and each other, with pairwise relations
  relational_features: true  # ranks along x and z, level, column height, top flag, centre
  exclude_source: true  # the reference is another block than the source
  block_offset: true  # each candidate reference has its own offset
  block_labels: true  # a labeled block reads its label's words and where the sentence spells them
  label_spelling: loose  # typos, number words used as names and other names spell a label too
  axis_references: true  # each axis of the target reads its own reference: "below 8, in line with 6"
loss:
  reference_weight: 1.0  # -log P(R in the blocks the target touches)
  target_distance: euclidean  # the expectation loss is the distance the target mean reports
  readout: grid  # t_E on the lattice of 1/6 m every labeled target lies on
train:
  epochs: 12  # 11,871 sentences an epoch
  mirror: 0.5  # left/right mirror augmentation
  data: labeled  # the labeled training sentences (A0 moves); labeled dev selects
  global_noise_on: none  # the labeled targets are exact grid positions: no shift of the target
  average_from: 5  # from the 5th epoch on, the running mean of the end-of-epoch weights
