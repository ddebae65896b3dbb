# Completion transformer for 2 CPU cores: the cpu-small GPT (decoder) + a 2-layer bidirectional hull encoder
# of the same width; matches the cpu-small VQUDF (K=8 -> 512 tokens, 64 codes).
model:
  # codebook_size, grid_size, block_size: from the token set (the VQUDF that made it)
  n_layer: 4            # decoder blocks (causal, KV-cached)
  n_encoder_layer: 2    # hull encoder blocks (bidirectional, run once per hull)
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
