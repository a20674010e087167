# KITTI raw (Eigen split), the paper's settings (§4.1, supplement loss-weight table).
# Prepare the data first: `dacsac-lite prepare kitti ...` writes the prepared-sequence folder below.
# Adam 1e-4 (betas 0.9/0.999), batch 4, 1,000 sampled snippets an epoch, 10 epochs a phase,
# SC-SfMLearner augmentation, random box margin up to 10 %. The paper trains on 2 GPUs:
#   torchrun --nproc_per_node=2 -m dacsac_lite.cli train --config configs/kitti.yaml
data:
  root: data/kitti_prepared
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
loss:
  # A departure (issue 17): Monodepth2's auto-mask drops from L_p the pixels the unwarped source already fits
  # (static frames, cars moving with the camera). Without it, on frames where the car creeps in traffic, L_p
  # explains the co-moving cars as static scenery and L_s / L_g flatten the depth. Paper: --set loss.auto_mask=false
  auto_mask: true
train:
  phases: [1, 2, 3]
  epochs: [10, 10, 10]
  samples_per_epoch: 1000
  batch_size: 4
  lr: 1.0e-4
  betas: [0.9, 0.999]
  out_dir: runs/kitti
  val_snippets: 200
