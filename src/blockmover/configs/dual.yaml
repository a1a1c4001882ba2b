# Table 1 "Dual Attention": word-to-block then block-to-instruction attention.
name: dual
model:
  attention: dual
