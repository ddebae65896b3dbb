# A small VQUDF that trains in minutes on 2 CPU cores (demo, tests): a scaled-down `recommended`.
#   [small]  shrunk for 2 CPU cores        [rec]  as in `recommended` (see there for the source)
#   [toolkit] run settings     [paper] / [NDF] / [standard]  as in `paper` (see there)
model:
  input_resolution: 32      # [small] the cpu-small prep preset's 32^3 (stated so the model builds without a cache)
  grid_size: 8              # [small] K = 8: 512 tokens per shape
  encoder:
    channels: [8, 16, 32, 32, 32, 32]  # [small] a slimmer IF-Net
    scales: [0, 1, 2, 3, 4, 5, 6]      # [rec] all 7 scales
    resample: trilinear                # [paper]
  quantizer:
    codebook_size: 64       # [small] 64 codes ...
    code_dim: 32            # [small] ... of dim 32
    beta: 0.25              # [rec]
    init: kmeans            # [rec] k-means from 2 x 64 vectors (one batch of 4 x 512 suffices)
    init_vectors: 0         # [rec] 0: 2 x codebook_size
    init_max_batches: 64    # [rec]
    kmeans_iters: 10        # [rec]
    ema: false              # [paper] codebook trained by the loss
    ema_decay: 0.99         # unused with ema: false
    restart_dead: true      # [rec]
    restart_every: 10       # [small] short runs: check every 10 steps
    dead_threshold: 1.0     # [rec]
    buffer_size: 8192       # [small] recommended: 16384
    l2_normalize: false     # [standard]
  decoder:
    hidden: [128, 128, 128] # [small]
    offset_grid_units: 0.0722  # [NDF]
    use_point_coords: true  # [NDF]
    relu_passthrough_grad: true  # [rec]
loss:
  kind: l2                  # [paper] ||UDF_pred - UDF_gt||^2
  clamp: 0.1                # [NDF]
  reduction: sum            # [NDF] summed over the query points
  vq_weight: 1.0            # [paper]
data:
  n_points: 1024            # [small]
  val_n_points: 4096        # [small]
  sigma_fractions: [0.01, 0.49, 0.5]  # [NDF] share of sigma 0.08 / 0.02 / 0.003 among the near-surface queries
  uniform_fraction: 0.1     # [rec] 10% uniform in the box: trains the far field
train:
  lr: 1.0e-3                # [small] a small model on few shapes trains fast at 1e-3
  betas: [0.9, 0.999]       # [standard] Adam defaults
  weight_decay: 0.0         # [paper]
  batch_size: 4             # [small]
  grad_clip: 1.0            # [rec]
  max_steps: 2000           # [toolkit]
  val_every: 100            # [toolkit]
  val_max_batches: 0        # [toolkit]
  checkpoint_every: 100     # [toolkit]
  keep_checkpoint_every: 0  # [toolkit]
  log_every: 10             # [toolkit]
  seed: 0                   # [toolkit]
  num_workers: 0            # [toolkit]
  amp: auto                 # [toolkit]
  device: auto              # [toolkit]
  progress: true            # [toolkit]
