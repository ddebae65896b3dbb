# The paper's latent transformer (FullFormer, sec. 4 "Training details"): 12 layers, 8 heads, codebook 8192,
# K = 16 -> 4096 code tokens per shape, Adam, lr 4.5e-6, batch size 1.
# Not stated in the paper, taken from the authors' released code: n_embd 1024; 30% of input tokens kept
# (keep 0.3: 70% replaced by random codes while training). The paper's "sequence length 7952" does not
# follow from K = 16; the context here is K^3 + 2 = 4098 ([START] + 4096 codes + [END]).
# taming-transformers (where lr 4.5e-6 comes from) scales it by batch size x GPUs; raise train.lr with the batch.
model:
  codebook_size: 8192
  grid_size: 16
  block_size: 4098
  n_layer: 12
  n_head: 8
  n_embd: 1024
  dropout: 0.0
  bias: true
  keep: 0.3
train:
  lr: 4.5e-6
  betas: [0.9, 0.95]
  weight_decay: 0.0
  batch_size: 1
  grad_clip: 1.0
  max_steps: 500000
  val_every: 5000
  val_max_batches: 0
  checkpoint_every: 2000
  log_every: 50
  seed: 0
  amp: auto
  device: auto
