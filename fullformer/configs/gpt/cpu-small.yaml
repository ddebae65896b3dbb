# Small latent transformer for 2 CPU cores: matches the cpu-small VQUDF (K=8 -> 512 tokens, 64 codes).
# If your VQUDF differs, set model.codebook_size / model.grid_size / model.block_size (= K^3 + 2).
model:
  codebook_size: 64
  grid_size: 8
  block_size: 514       # K^3 + 2: [START] + 512 codes (+ room for [END])
  n_layer: 4
  n_head: 4
  n_embd: 128
  dropout: 0.0
  bias: true
  keep: 1.0             # input-token corruption off
train:
  lr: 3.0e-4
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
