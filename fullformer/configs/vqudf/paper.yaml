# VQUDF as the FullFormer paper states it (docs/reference.md, "The paper"). Every value:
#   [paper]    stated by the paper
#   [NDF]      the paper builds VQUDF on NDF and is silent; NDF's value (docs/reference.md, "NDF")
#   [standard] the paper is silent; the most standard choice, named as such
#   [toolkit]  a run setting with no bearing on the model (budgets, logging, hardware)
# Not in this preset on purpose (they are not in the paper): k-means init, dead-code restarts, lr 1e-4,
# the output-ReLU gradient pass-through, uniform far-field queries. See `recommended` and docs/presets.md.
model:
  input_resolution: null    # [paper] cars 256^3, planes/chairs 32^3: taken from the cache (prep preset decides)
  grid_size: 16             # [paper] K = 16 (4096 tokens per shape)
  encoder:
    channels: [16, 32, 64, 128, 128, 128]  # [NDF] IF-Net channels
    scales: [0, 1, 2, 3, 4, 5, 6]          # [paper] all multi-scale grids (1+16+32+64+128+128+128 = 497)
    resample: trilinear                    # [paper] trilinearly resampled to K^3
  quantizer:
    codebook_size: 8192     # [paper] V = 8192
    code_dim: 512           # [paper] codes of dim 512
    beta: 1.0               # [paper] VQ loss ||sg[z_e] - e||^2 + ||z_e - sg[e]||^2: both terms weight 1
    init: random            # [standard] VQ-VAE / taming uniform init (+-1/V); the paper names none
    kmeans_iters: 10        # unused with init: random
    ema: false              # [paper] codebook trained by the loss, not EMA
    ema_decay: 0.99         # unused with ema: false
    restart_dead: false     # [paper] no dead-code restarts
    restart_every: 100      # unused with restart_dead: false
    dead_threshold: 1.0     # unused
    buffer_size: 16384      # unused without k-means / restarts
    l2_normalize: false     # [standard] plain Euclidean codes
  decoder:
    hidden: [512, 256, 256]        # [NDF] decoder MLP 512-256-256-1
    offset_grid_units: 0.0722      # [NDF] 6 feature offsets of +-0.0722 (grid units)
    use_point_coords: true         # [NDF] the query point's coordinates join its features
    relu_passthrough_grad: false   # [NDF] plain ReLU on the output (UDF >= 0)
loss:
  kind: l2                  # [paper] ||UDF_pred - UDF_gt||^2
  clamp: 0.1                # [NDF] predictions and targets clamped at 0.1 (the paper is silent)
  reduction: sum            # [NDF] summed over the query points, then the batch mean
  vq_weight: 1.0            # [paper] reconstruction + VQ loss, unweighted
data:
  n_points: 10000           # [standard] query points per shape per step (not stated; the toolkit's default)
  val_n_points: 10000       # [toolkit]
  sigma_fractions: [0.01, 0.49, 0.5]  # [NDF] 1% / 49% / 50% of the queries from sigma 0.08 / 0.02 / 0.003
  uniform_fraction: 0.0     # [NDF] no uniform far-field queries
train:
  lr: 1.0e-6                # [paper] Adam, lr 1e-6 (NDF users report 1e-4 trains far better: `recommended`)
  betas: [0.9, 0.999]       # [standard] Adam defaults
  weight_decay: 0.0         # [paper] Adam (no weight decay)
  batch_size: 1             # [paper] batch size 1
  grad_clip: 0.0            # [standard] no gradient clipping (the paper names none)
  max_steps: 500000         # [toolkit] budget (the paper gives no step count)
  val_every: 5000           # [toolkit]
  val_max_batches: 0        # [toolkit]
  checkpoint_every: 2000    # [toolkit]
  keep_checkpoint_every: 50000  # [toolkit]
  log_every: 50             # [toolkit]
  seed: 0                   # [toolkit]
  num_workers: 4            # [toolkit]
  amp: auto                 # [toolkit] bf16 autocast on CUDA (fp32 on CPU); the paper trains on one 48 GB GPU
  device: auto              # [toolkit]
  progress: true            # [toolkit]
