# The reference model's run (issue "a reference model"): the CPU preset's networks and world (lite, 208x64,
# snippets of 3 frames, batch 4), trained long: 10k + 4k + 2k steps of phases 1-3 on 48 streets
# (scripts/train_reference.sh writes them, of seed 21, and evaluates on 8 streets of seed 7). Meant for a GPU
# machine (`train.device: auto`); on the 2-core CPU it takes about six hours of one core and resumes exactly
# (`--resume`). The shipped data_samples/checkpoints/synthetic_lite.pt is a shorter schedule of this config,
# 8000 + 200 + 200 steps (`train.epochs=[40,1,1]`, `train.samples_per_epoch=800`; about 72 min of one core) with
# the road-plane term L_rp added (`loss.weights.phase1.rp=0.1`, `loss.weights.phase3.rp=0.1`; not in this file,
# whose loss section the demo shares): its README has the commands and its numbers on held-out streets, and those
# of the earlier checkpoints.
# The motion is the ladder's rung-3 recipe (benchmarks/bench_motion_ladder.py, chapter 06): each line below under
# "departures" is a named option, and the paper's setting is one `--set` away (given beside it). With the paper's
# settings the object motion field is not learned (rung 3: EPE ratio 0.94-1.0 of a zero field); with these it
# is (0.62-0.78 on three seeds in the CPU preset's 400 steps, the demo's schedule until session 35).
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
  # departures (the paper's value): one motion per box found by the search, its mask from the search
  residual_in_boxes: true      # false
  rigid_boxes: true            # false
  motion_mask: true            # false (a fourth decoder channel: part of the architecture)
  box_search: true             # false
  box_owner: depth             # size
  search_mask: true            # false
  search_weight: 3.0           # 100 (the search's default; the paper has no search)
  search_margin: 0.01          # 0.3
loss:
  csac_relative_floor: 0.3     # 0 (CSAC's per-axis floor on |v_h| only)
  weights:
    phase2: {mp: 0.17, g: 30}  # mp 0.5, g 1 (the supplement's)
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
