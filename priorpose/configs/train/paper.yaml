# paper (joint): the paper's model sizes (N_obs 1024, 224 crop, 512 prior points, D 256,
# 6 blocks) for GPUs. The paper's optimisation details are in its supplementary material,
# which we do not have: the optimiser and schedule below are ours.
# priorpose train --config paper --out runs/paper --device cuda
# torchrun --nproc_per_node 4 -m priorpose.cli.train_cmd --config paper --device cuda
data:
  train_roots: [data/synthnocs/train]
  val_roots: [data/synthnocs/val]
  n_points: null
  crop_size: null
  augment: true
  num_workers: 8
  max_val_samples: 1024
  group_by_frame: false # the sample cache makes grouping unnecessary (docs/training.md)
model:
  name: priorpose.paper   # priorpose models; ModelConfig overrides below
  fusion: seeded
loss: {}
train:
  steps: 100000
  batch_size: 32        # per GPU
  lr: 5.0e-4
  weight_decay: 1.0e-4
  warmup_steps: 2000
  min_lr_ratio: 0.01
  grad_clip: 1.0
  amp: bf16
  seed: 0
  checkpoint_every: 1000
  keep_every: 10000
  log_every: 50
  val_every: 5000
  eval_map: true
