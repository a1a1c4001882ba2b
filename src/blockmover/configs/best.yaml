# Beyond the paper: the full model plus the levers that helped on dev and on the k-fold inside
# train (docs/best.md, where every candidate's numbers are), trained on both halves of the Bisk
# data: the blank sentences and, each epoch, 2,500 of the labeled half's single-block sentences,
# its blocks reading their digit or logo labels (docs/labeled.md); its templated sentences read
# as a careful reader reads (v6); each target axis reading its own reference block, trained on
# the distance itself, its weights averaged over epochs (v7); trained 30 epochs, not 20 (v8);
# each world read as given and mirrored, the two readings averaged (v9); 8 more templated
# sentences per start state placed by three and four spaces or diagonally (v14).
# Each key is one lever; all but the epoch count are off in the paper's configs.
name: best
model:
  relation_layers: 2  # blocks read the words and each other, with pairwise relations
  relational_features: true  # ranks along x and z, level, column height, top flag, centre
  exclude_source: true  # the reference is another block than the source
  block_offset: true  # each candidate reference has its own offset
  block_labels: true  # a labeled block reads its label's words and where the sentence spells them
  axis_references: true  # each axis of the target reads its own reference (v7)
  mirror_average: sides  # targets read both ways; sources too where the sentence names a side (v9)
loss:
  reference_weight: 1.0  # -log P(R in the blocks the target touches)
  target_distance: euclidean  # the expectation loss is the distance the target mean reports (v7)
train:
  mirror: 0.5  # left/right mirror augmentation
  synthetic: 16  # templated instructions per blank train start state
  synthetic_grammar: careful  # stack tops, corners, fourth, neighbours, two spaces (v6)
  synthetic_core: 0.5  # half of them of the extended grammar's kinds: rows, third, above/below
  synthetic_counted: 8  # and 8 more: three and four spaces away, or diagonal (v14)
  data: both  # the blank and the labeled training sentences; blank dev selects
  labeled_per_epoch: 2500  # labeled sentences drawn afresh each epoch
  average_from: 5  # from the 5th epoch on, the running mean of the end-of-epoch weights (v7)
  epochs: 30  # the last ten still gain on the k-fold (v8, research/best-v8-rule.md)
