# Small latent transformer for 2 CPU cores (demo, tests). codebook_size, grid_size and block_size come from
# the token set (so from the VQUDF it was encoded with; cpu-small VQUDF: 64 codes, K = 8, 514 context).
#   [small] shrunk for 2 CPU cores   [nanoGPT] nanoGPT's setting   [paper] / [standard] / [toolkit] as in `paper`
model:
  n_layer: 4                # [small]
  n_head: 4                 # [small]
  n_embd: 128               # [small]
  dropout: 0.0              # [standard]
  bias: true                # [standard]
  keep: 1.0                 # [paper] input-token corruption off
train:
  lr: 3.0e-4                # [small] nanoGPT's small-model rate
  betas: [0.9, 0.95]        # [standard] taming / nanoGPT transformer betas
  weight_decay: 0.0         # [paper]
  batch_size: 8             # [small]
  grad_clip: 1.0            # [nanoGPT]
  max_steps: 2000           # [toolkit]
  val_every: 200            # [toolkit]
  val_max_batches: 4        # [toolkit]
  checkpoint_every: 200     # [toolkit]
  log_every: 10             # [toolkit]
  seed: 0                   # [toolkit]
  amp: auto                 # [toolkit]
  device: auto              # [toolkit]
