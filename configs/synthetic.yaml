# CPU preset on the synthetic world: "lite" networks (1/4 of the channels), 208x64 snippets of 3 frames,
# 250 + 100 + 50 steps of batch 4 (phases 1, 2, 3), one CPU thread. This is what `dacsac-lite demo` trains
# (5 min 50 s to 7 min 44 s on an idle 2-core machine, data and pictures included; 6 min 33 s last).
# The loss weights are the paper's (the phase table); only the schedule is short and the learning rate
# higher (5e-4 instead of 1e-4; at 1e-3 the depth can saturate at max_depth in the first steps, when the
# height prior L_h pulls the initial 0.2 m depth up to the scene's scale).
# One thread: these small convolutions gain little from a second one, and on a busy machine a second
# OpenMP thread waiting for a core makes each step several times slower.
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
