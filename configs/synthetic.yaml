# CPU preset on the synthetic world: "lite" networks (1/4 of the channels), 208x64 snippets of 3 frames,
# 250 + 100 + 50 steps of batch 4 (phases 1, 2, 3), one CPU thread. This is what `dacsac-lite demo --paper` trains
# (5 min 50 s to 7 min 44 s on an idle 2-core machine, data and pictures included, with an earlier code version);
# `dacsac-lite demo` trains it with the motion recipe below (4 min 51 s beside one other job).
# The loss weights are the paper's (the phase table); only the schedule is short and the learning rate
# higher (5e-4 instead of 1e-4; at 1e-3 the depth can saturate at max_depth in the first steps, when the
# height prior L_h pulls the initial 0.2 m depth up to the scene's scale).
# One thread: these small convolutions gain little from a second one, and on a busy machine a second
# OpenMP thread waiting for a core makes each step several times slower.
# The oracle ladder's motion recipe (benchmarks/bench_motion_ladder.py --recipe, chapter 06) is not in this file,
# which keeps the paper's settings: with them the object motion field is not learned (rung 1 with the true depth
# and camera motion: EPE ratio 0.97 after 600 steps of phase 2). `dacsac-lite demo` adds it (the `model` and `loss`
# sections of configs/reference.yaml; `demo --paper` leaves them out); the ladder adds its parts as --sets:
#   --set loss.weights.phase2.mp=0.17 --set loss.weights.phase2.g=30 --set loss.csac_relative_floor=0.3
#   --set model.residual_in_boxes=true
# With one vector per box, its motion along the optical axis and its 0-or-1 mask found by a search (add
# --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --set model.box_owner=depth
# --set model.search_mask=true) rung 1 reaches an EPE ratio of 0.25-0.27 and a moving IoU of 0.65 in 600 steps.
# The full pipeline needs the search to trust the image more than the depth it has learned (add
# --set model.search_weight=3 --set model.search_margin=0.01): in the CPU preset's schedule on the ladder's 24 training and
# 4 validation streets 0.62-0.78 and 0.50-0.53 on three seeds of three (Otsu foreground 0.34-0.37; with the search's
# defaults 0.78, 0.78, 0.94; bench_motion_ladder.py); on 36 held-out streets (`--test`, seeds 11-13) 0.68-0.83, the
# mean of the three sets 0.78, 0.74, 0.78 (defaults 0.96-1.12). The demo itself (5 training streets, 1 validation
# street): EPE ratio 0.795, IoU 0.555 (Otsu 0.314), depth AbsRel 0.216, 291 s beside one other job (README).
# Standalone (write the data first, at the same resolution so nothing is resized):
#   dacsac-lite synth --out out/synthetic --sequences 6 --frames 20 --height 64 --width 208 --seed 1
#   dacsac-lite train --config configs/synthetic.yaml
data:
  root: out/synthetic
  height: 64
  width: 208
  snippet_length: 3
  augment: true
  box_margin: 0.1
model:
  preset: lite
  dam_position: last
  shared_encoder: true
  inverse_consistent_ego: true   # T_21 = inverse of T_12, both from the two ego calls (a departure: pipeline.inverse_consistent_poses)
train:
  phases: [1, 2, 3]
  epochs: [5, 2, 1]
  samples_per_epoch: 200
  batch_size: 4
  lr: 5.0e-4
  num_threads: 1
  out_dir: runs/synthetic
  val_snippets: 16
