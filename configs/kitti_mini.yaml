# The KITTI mini checkpoint (issue "real data learns"; data_samples/checkpoints/README.md, "KITTI mini"):
# the session-35 reference synthetic checkpoint (git history: `git show 9b2047b:data_samples/checkpoints/synthetic_lite.pt
# > out/synthetic_lite_s35.pt`) fine-tuned on the first 15 of the 20 real frames of ../shared/real/kitti_raw_mini,
#   dacsac-lite train --config configs/kitti_mini.yaml --init out/synthetic_lite_s35.pt --out runs/kitti_mini
# DepthNet only: 200 steps of phase 1 at 208x64 with the ego-motion network frozen as the synthetic world trained
# it. On these frames the phase-1 objective prefers a camera driving backwards (the overtaking tanker), and
# fine-tuning the ego network as well either reverses the camera or breaks the depth (README); the synthetic
# ego network drives forwards here zero-shot and keeps doing so. The model section is configs/reference.yaml's,
# so that --init fits the reference checkpoint (the residual branch is not trained: the mini set has no boxes).
data:
  root: out/kitti_mini/train_frames   # `dacsac-lite prepare kitti ... --static-frames kitti_mini_heldout.txt`
  height: 64
  width: 208
  snippet_length: 3
  augment: true
  box_margin: 0.1
  num_workers: 0
model:
  preset: lite
  dam_position: last
  shared_encoder: true
  inverse_consistent_ego: true
  residual_in_boxes: true
  rigid_boxes: true
  motion_mask: true
  box_search: true
  box_owner: depth
  search_mask: true
  search_weight: 3.0
  search_margin: 0.01
loss:
  auto_mask: true   # configs/kitti.yaml's departure (without it the depth breaks here: AbsRel 0.72 after 200 steps)
train:
  phases: [1]
  epochs: [8, 0, 0]
  samples_per_epoch: 100
  batch_size: 4
  lr: 5.0e-5        # 1e-4 (configs/kitti.yaml): 0.254 / 0.259 after the same 200 steps (README)
  freeze: [motion_encoder, ego_decoder]   # a departure: the paper trains them in phase 1
  num_threads: 1
  checkpoint_every: 50
  val_snippets: 200
  progress: false
  out_dir: runs/kitti_mini
