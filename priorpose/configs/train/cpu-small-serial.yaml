# cpu-small (serial): sized to train a useful model in about an hour on 2 CPU cores.
# priorpose synth --out data/synthnocs --split train --frames 3000 --workers 2
# priorpose synth --out data/synthnocs --split val
# priorpose train --config cpu-small-serial --out runs/cpu-small-serial
data:
  train_roots: [data/synthnocs/train]
  val_roots: [data/synthnocs/val]
  n_points: null        # null: the model's n_obs (512 for cpu-small)
  crop_size: null       # null: the model's crop_size (96 for cpu-small)
  augment: true
  num_workers: 0        # in-process loading from the sample cache (~3 ms per item)
  max_val_samples: 128
  group_by_frame: false # the sample cache makes grouping unnecessary (docs/training.md)
model:
  name: priorpose-serial.cpu-small   # priorpose models; ModelConfig overrides below
  fusion: seeded
loss: {}                # LossConfig defaults (priorpose.losses.LossConfig)
train:
  steps: 3000
  batch_size: 16
  lr: 1.0e-3
  weight_decay: 1.0e-4
  warmup_steps: 100
  min_lr_ratio: 0.01
  grad_clip: 1.0
  amp: "off"
  seed: 0
  checkpoint_every: 100
  keep_every: 500
  log_every: 10
  val_every: 500
  eval_map: true
