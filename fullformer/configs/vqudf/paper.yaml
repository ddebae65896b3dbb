# VQUDF as described in the FullFormer paper (REFERENCE.md section 1): 256^3 input, all 7 IF-Net scales
# (497 channels) trilinearly resampled to K=16 and projected to 512-dim codes, a codebook of 8192 codes,
# squared UDF error, Adam at lr 1e-6, batch 1.
# NOTE: lr 1e-6 is the paper's value and is kept here on purpose; NDF users report 1e-4 works far better
# (override with --set train.lr=1e-4). The codebook measures (k-means init, dead-code restarts) are not in
# the paper; set quantizer.init=random and quantizer.restart_dead=false for the paper's plain VQ.
model:
  input_resolution: 256
  grid_size: 16
  encoder:
    channels: [16, 32, 64, 128, 128, 128]
    scales: [0, 1, 2, 3, 4, 5, 6]
    resample: trilinear
  quantizer:
    codebook_size: 8192
    code_dim: 512
    beta: 0.25
    init: kmeans
    kmeans_iters: 10
    ema: false
    ema_decay: 0.99
    restart_dead: true
    restart_every: 100
    dead_threshold: 1.0
    buffer_size: 16384
    l2_normalize: false
  decoder:
    hidden: [512, 256, 256]
    offset_grid_units: 0.0722
    use_point_coords: true
    relu_passthrough_grad: true
loss:
  kind: l2
  clamp: 0.1
  reduction: sum          # ||UDF_pred - UDF_gt||^2 summed over the query points (paper, NDF)
  vq_weight: 1.0
data:
  n_points: 10000
  val_n_points: 10000
train:
  lr: 1.0e-6
  betas: [0.9, 0.999]
  weight_decay: 0.0
  batch_size: 1
  grad_clip: 1.0
  max_steps: 500000
  val_every: 5000
  val_max_batches: 0
  checkpoint_every: 2000
  keep_checkpoint_every: 50000
  log_every: 50
  seed: 0
  num_workers: 4
  amp: auto
  device: auto
  progress: true
