# The reference model's run (issue "a reference model"): the CPU preset's networks and world (lite, 208x64,
# snippets of 3 frames, batch 4), trained long: 10k + 4k + 2k steps of phases 1-3 on 48 streets
# (scripts/train_reference.sh writes them and evaluates on 8 streets of another seed). Meant for a GPU
# machine (`train.device: auto`); on the 2-core CPU it takes about a day and resumes exactly (`--resume`).
# The loss weights are the paper's (the phase table). The motion recipe of benchmarks/bench_motion_ladder.py
# is one `--set` each away: loss.weights.phase2.mp=0.17 loss.weights.phase2.g=30 loss.csac_relative_floor=0.3
# model.residual_in_boxes=true (on rung 1 it halves the motion error; in the short full-pipeline runs it did
# not help, so it is not the default).
data:
  root: out/reference_data
  height: 64
  width: 208
  snippet_length: 3
  augment: true
  box_margin: 0.1
model:
  preset: lite
  dam_position: last
  shared_encoder: true
  inverse_consistent_ego: true
train:
  phases: [1, 2, 3]
  epochs: [40, 16, 8]
  samples_per_epoch: 1000
  batch_size: 4
  lr: 5.0e-4
  device: auto
  num_threads: 1
  out_dir: runs/reference
  val_snippets: 32
  checkpoint_every: 500
