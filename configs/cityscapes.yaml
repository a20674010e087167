# Cityscapes sequences, the paper's settings (§4.1, supplement loss-weight table).
# Prepare the data first: `dacsac-lite prepare cityscapes ...` writes the prepared-sequence folder below.
# Adam 1e-4 (betas 0.9/0.999), batch 4, 1,000 sampled snippets an epoch, 10 epochs a phase,
# SC-SfMLearner augmentation, random box margin up to 10 %. The paper trains on 2 GPUs:
#   torchrun --nproc_per_node=2 -m dacsac_lite.cli train --config configs/cityscapes.yaml
data:
  root: data/cityscapes_prepared
  height: 256
  width: 832
  snippet_length: 3
  augment: true
  box_margin: 0.1
  num_workers: 4
model:
  preset: paper
  dam_position: last
  shared_encoder: true
  inverse_consistent_ego: true   # T_21 = inverse of T_12, both from the two ego calls (a departure: pipeline.inverse_consistent_poses)
  imagenet_weights: null   # path to a torchvision resnet18 state dict (the paper starts from ImageNet)
train:
  phases: [1, 2, 3]
  epochs: [10, 10, 10]
  samples_per_epoch: 1000
  batch_size: 4
  lr: 1.0e-4
  betas: [0.9, 0.999]
  out_dir: runs/cityscapes
  val_snippets: 200
