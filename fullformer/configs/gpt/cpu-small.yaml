# Small latent transformer for 2 CPU cores (demo, tests). codebook_size, grid_size and block_size come from
# the token set (so from the VQUDF it was encoded with; cpu-small VQUDF: 64 codes, K = 8, 514 context).
model:
  n_layer: 4                # [small]
  n_head: 4
  n_embd: 128
  dropout: 0.0
  bias: true
  keep: 1.0                 # input-token corruption off
train:
  lr: 3.0e-4                # [small] nanoGPT's small-model rate
  betas: [0.9, 0.95]
  weight_decay: 0.0
  batch_size: 8
  grad_clip: 1.0
  max_steps: 2000
  val_every: 200
  val_max_batches: 4
  checkpoint_every: 200
  log_every: 10
  seed: 0
  amp: auto
  device: auto
