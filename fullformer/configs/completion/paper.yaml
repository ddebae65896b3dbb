# Completion at the paper's scale: the paper's latent transformer as the decoder (12 layers, 8 heads,
# n_embd 1024, codebook 8192, K = 16 -> 4096 code tokens, keep 0.3 as in the authors' code) plus a 4-layer
# bidirectional hull encoder of the same width (our choice; the paper has no completion model).
# Cost per shape: decoder context 4098 tokens (unchanged from the GPT), encoder 4096 tokens run once per hull.
model:
  # codebook_size, grid_size, block_size: from the token set (the VQUDF that made it)
  n_layer: 12
  n_encoder_layer: 4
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
