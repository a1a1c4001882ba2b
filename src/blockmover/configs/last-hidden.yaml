# Table 1 "Last Hidden State Attention": full model with c_i^T W_A h_m attention.
name: last-hidden
model:
  attention: last-hidden
