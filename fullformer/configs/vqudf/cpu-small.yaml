# A small VQUDF that trains in minutes on 2 CPU cores: 32^3 input, a slimmer IF-Net (all 7 scales kept),
# K=8 (512 tokens per shape), 64 codes of dim 32, a small decoder MLP, lr 1e-3.
model:
  input_resolution: 32
  grid_size: 8
  encoder:
    channels: [8, 16, 32, 32, 32, 32]
    scales: [0, 1, 2, 3, 4, 5, 6]
    resample: trilinear
  quantizer:
    codebook_size: 64
    code_dim: 32
    beta: 0.25
    init: kmeans
    kmeans_iters: 10
    ema: false
    ema_decay: 0.99
    restart_dead: true
    restart_every: 10
    dead_threshold: 1.0
    buffer_size: 8192
    l2_normalize: false
  decoder:
    hidden: [128, 128, 128]
    offset_grid_units: 0.0722
    use_point_coords: true
    relu_passthrough_grad: true
loss:
  kind: l2
  clamp: 0.1
  reduction: sum          # ||UDF_pred - UDF_gt||^2 summed over the query points (paper, NDF)
  vq_weight: 1.0
data:
  n_points: 1024
  val_n_points: 4096
train:
  lr: 1.0e-3
  betas: [0.9, 0.999]
  weight_decay: 0.0
  batch_size: 4
  grad_clip: 1.0
  max_steps: 2000
  val_every: 100
  val_max_batches: 0
  checkpoint_every: 100
  keep_checkpoint_every: 0
  log_every: 10
  seed: 0
  num_workers: 0
  amp: auto
  device: auto
  progress: true
