# The paper's latent transformer (FullFormer sec. 4 "Training details"; docs/reference.md, "The paper").
#   [paper] stated by the paper   [standard] the paper is silent: the most standard choice, named as such
#   [tokens] not set here: declared once by the token set (so by the VQUDF checkpoint)   [toolkit] run settings
# codebook_size (8192 with the paper VQUDF), grid_size (K = 16) and block_size (K^3 + 2 = 4098) come from the
# token set. The paper's "sequence length 7952" does not follow from K = 16 and is not used.
# Not here on purpose: keep 0.3 (input-token corruption, from the authors' code: a train/sample mismatch under
# plain maximum likelihood; see `authors`).
model:
  n_layer: 12               # [paper] 12 layers
  n_head: 8                 # [paper] 8 heads
  n_embd: 512               # [standard] not stated; 8 heads x 64 dims (Transformer-base width). authors: 1024
  dropout: 0.0              # [standard] taming-transformers' GPT default (no dropout)
  bias: true                # [standard]
  keep: 1.0                 # [paper] plain maximum likelihood: inputs are the true codes
train:
  lr: 4.5e-6                # [paper] Adam, lr 4.5e-6 (taming scales it by batch x GPUs)
  betas: [0.9, 0.95]        # [standard] taming / nanoGPT transformer betas
  weight_decay: 0.0         # [paper] Adam (no weight decay)
  batch_size: 1             # [paper]
  grad_clip: 0.0            # [standard] no clipping (taming clips none)
  max_steps: 500000         # [toolkit]
  val_every: 5000           # [toolkit]
  val_max_batches: 0        # [toolkit]
  checkpoint_every: 2000    # [toolkit]
  log_every: 50             # [toolkit]
  seed: 0                   # [toolkit]
  amp: auto                 # [toolkit] bf16 autocast on CUDA
  device: auto              # [toolkit]
