"""The oracle ladder of the residual (object) motion field: how much of it is learned, rung by rung.

Each rung gives the networks more to learn, so a failure can be placed:

- rung 0, supervised: the residual branch fitted to the true field (L2 on every pixel of the pairs
  (s+1, s)) with the true depth and camera motion as inputs: can the network and its output scale
  represent the field at all?
- rung 1, ground-truth depth and pose (`train.oracle=[depth,pose]`), self-supervised: does the objective
  reward the true motion when nothing else is wrong?
- rung 2, ground-truth pose, learned depth (`train.oracle=[pose]`): phase 1 trains the depth, then the
  motion phase;
- rung 3, the full pipeline: the demo's three phases, nothing given.

Rungs 1-3 are `Trainer` runs of `configs/synthetic.yaml` (lite networks, 208x64, batch 4, one thread) with
validation every `--every` steps on streets the model never saw (`train.validation`: EPE ratio, cosine,
moving IoU with its baselines, L_p on moving / static pixels); the motion phases are `--phase2-steps` of
phase 2 (no L_mr) then `--steps` of phase 3, as the paper's scheme orders them. Any config field changes with `--set` (e.g. an objective variant:
`--set loss.gammas=[1,0]`), so every variant of the objective is one command. The config is
`configs/synthetic.yaml` (the paper's weights); `--recipe` adds the motion recipe of the table below.

    python benchmarks/bench_motion_ladder.py --rung 1 --steps 0 --phase2-steps 600 --name paper_p2
    python benchmarks/bench_motion_ladder.py --rung 1 --recipe --phase2-steps 400 --steps 200 --name recipe
    python benchmarks/bench_motion_ladder.py --rung 3 --phase2-steps 100 --steps 50 --name demo   # demo schedule
    python benchmarks/bench_motion_ladder.py --rung 1 --recipe --steps 0 --phase2-steps 600 --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --name n1_p2_600_rigid_bsearch_s0
    python benchmarks/bench_motion_ladder.py --rung 1 --recipe --steps 0 --phase2-steps 600 --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --set model.box_owner=depth --set model.search_mask=true --name n1_bs_smaskd_s0
    python benchmarks/bench_motion_ladder.py --rung 3 --recipe --phase2-steps 100 --steps 50 --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --set model.box_owner=depth --set model.search_mask=true --name n3_demo_smaskd_s0
    python benchmarks/bench_motion_ladder.py --rung 3 --recipe --phase2-steps 100 --steps 50 --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --set model.box_owner=depth --set model.search_mask=true --set model.search_weight=3 --set model.search_margin=0.01 --set train.seed=2 --name n3_demo_sw3_s2
    python benchmarks/bench_motion_ladder.py --profile [--recipe]                        # no training
    python benchmarks/bench_motion_ladder.py --recipe --diagnose runs/ladder/NAME/last.pt  # where the IoU is lost
    python benchmarks/bench_motion_ladder.py --recipe --spread                           # a car's vector on its box?
    python benchmarks/bench_motion_ladder.py --quick                                     # smoke run
    python benchmarks/bench_motion_ladder.py --rung 3 --recipe --set ... --test runs/ladder/NAME/phase3.pt --test-seed 12  # held out

Writes benchmarks/results/ladder/<name>.json (config overrides, every validation record, s/step, and whether
the issue's rung-1 or rung-3 targets hold at the last validation, `targets`); `--test` writes
benchmarks/results/ladder/<name>_seed<S>.json (each checkpoint's metrics on 12 streets of seed S, written once
under out/ladder_test<S>: streets no setting was chosen on).
`--profile` trains nothing: the objective along the line from no motion to the true field
(`objective.objective_profile`) and how well its descent direction points at the truth.

Measured (2-core CPU, two runs side by side, one torch thread each, about 1 s per phase-2 step; 24 training
streets of seed 1, validation on 24 snippets of 4 streets of seed 7 with the 10 % random box margin; on
these streets the box alone scores a moving IoU of 0.62, the Otsu foreground 0.63, CSAC on the true field
0.79 with `csac_relative_floor` 0.3 and 0.70 without). Each row adds the changes it names as `--set`s;
R = `--recipe` (phase 2: mp 0.17, g 30; `csac_relative_floor` 0.3; `residual_in_boxes`), with mp 0.17 and
g 30 in phase 3 too in the rows that continue into phase 3.
Rung 1, EPE ratio / cosine / moving IoU at steps 200, 400, 600 of the motion phases:

    variant (rung 1)                                        200                 400                 600
    paper, phase 3 from a zero field (--steps 600)          1.70 -0.12 0.09     1.19 -0.10 0.04     1.37 -0.07 0.04
    paper, phase 2 (--steps 0 --phase2-steps 600)           0.99  0.26 0.00     0.98  0.38 0.01     0.97  0.47 0.00
    phase 2, mp 0.17, g 3, floor 0.3                        0.94  0.53 0.04     0.80  0.70 0.07     0.78  0.76 0.05
      + residual_in_boxes                                   0.89  0.46 0.05     0.86  0.70 0.05     0.72  0.79 0.06
      + photometric_blur [2, 4] (no boxes)                  0.96  0.49 0.04     0.72  0.63 0.14     0.69  0.77 0.09
      + train.lr 1e-3 (no boxes)                            0.93  0.57 0.03     0.75  0.75 0.06     0.72  0.73 0.05
      + residual_in_boxes + model.residual_scale 0.1        0.94  0.37 0.05     0.83  0.55 0.05     0.82  0.78 0.05
    phase 2, mp 0.17, g 10, floor 0.3                       0.89  0.55 0.08     0.67  0.68 0.13     0.57  0.82 0.12
      + residual_in_boxes                                   0.87  0.79 0.04     0.65  0.84 0.11     0.52  0.84 0.14
    phase 2, R (g 30)                                       0.84  0.60 0.11     0.63  0.74 0.14     0.46  0.85 0.18
      + photometric_blur [2, 4]                             0.80  0.56 0.15     0.61  0.77 0.16     0.50  0.83 0.19
    phase 2 R 600 steps, then phase 3 R (L_mr 0.2), --init   +100: 0.41 0.86 0.24    +200: 0.40 0.87 0.24
    phase 2 g 10 + boxes 600, then phase 3 without L_mr      +100: 0.54 0.84 0.13    +200: 0.60 0.83 0.10
    phase 2 g 10 + boxes 600, then phase 3 with L_mr 0.2     +100: 0.65 0.79 0.19    +200: 0.58 0.82 0.18
    rung 0, supervised fit (L2 to the true field)           0.52  0.88 0.31     0.50  0.95 0.29     0.41  0.96 0.31

    phase 2 R 400 steps, then phase 3 R 200 steps           400: 0.63 0.74 0.14  500: 0.46 0.79 0.18  600: 0.45 0.82 0.18

    phase 2 R 600 steps, then phase 3 R (L_mr 0.2) 600 steps, --resume'd once (n1_recipe_600_600):
        phase 2:  200: 0.82 0.56 0.12   400: 0.52 0.84 0.17   600: 0.55 0.86 0.14
        phase 3: +100: 0.37 0.85 0.21  +200: 0.36 0.86 0.22  +400: 0.35 0.88 0.21  +600: 0.38 0.83 0.21
    from its phase-2 weights, phase 3 R with lambda_mr 1.0     +100: 0.94 0.81 0.16    +200: 0.96 0.75 0.17
    from its phase-2 weights, phase 3 R with lambda_ms 10      +100: 0.41 0.84 0.19    +200: 0.45 0.82 0.18
    rung 0 with model.refine_channels 32 (wider fine blocks)    100: 0.62 0.82 0.33   200: 0.49 0.93 0.31
                                                                300: 0.45 0.94 0.34   400: 0.68 0.95 0.30
      (rung 0 as in the table, floor 0.3, same steps)           100: 0.72 0.75 0.39   200: 0.52 0.88 0.32
                                                                300: 0.47 0.92 0.31   400: 0.50 0.95 0.30
    rung 0 for 3000 steps (floor 0.3; n0_sup_3000)             500: 0.54 0.94 0.27  1000: 0.37 0.96 0.39
                                                               1500: 0.31 0.98 0.51  2000: 0.34 0.98 0.50
                                                               2500: 0.30 0.98 0.56  3000: 0.32 0.99 0.54
    rung 1, R 600 + phase 3 600 as above, then phase 3 R 1800 more (--init its last.pt; n1_recipe_p3_long):
        +300: 0.33 0.89 0.20  +600: 0.31 0.90 0.21  +900: 0.32 0.88 0.20  +1200: 0.31 0.92 0.21
        +1500: 0.32 0.87 0.19  +1800: 0.39 0.91 0.22   (3000 steps in all)
    rung 1, R phase 2 with lambda_p 0 (no L_p at all; n1_recipe_no_lp)
        150: 0.99 0.25 0.00   300: 0.67 0.70 0.12   450: 0.53 0.78 0.18   600: 0.49 0.84 0.16
    from the R phase-2 checkpoint, phase 3 R with `loss.csac_attract` (L_mr + a x attraction_loss, new):
        a 1 (out-of-repo run of the same code)  +100: 0.37 0.88 0.24  +200: 0.38 0.80 0.28  +300: 0.39 0.86 0.27
                                                +400: 0.37 0.77 0.26
        a 5 (n1_p3_attract5)                    +100: 0.54 0.89 0.28  +200: 0.55 0.83 0.35  +300: 0.62 0.82 0.30
                                                +400: 0.63 0.84 0.36 (out-of-repo run)
      (the paper's L_mr alone from the same weights: +100 0.37 0.85 0.21, +200 0.36 0.86 0.22): the attraction
      raises the IoU to 0.26-0.36, the best self-supervised so far, at the price of a larger EPE ratio with a 5
      (the refined vector it pulls to is shorter than the truth); still far from 0.6. Longer, a 5 does not hold
      (n1_p3_attract5_800): +200 0.54 0.81 0.37  +400 0.59 0.86 0.30  +600 0.73 0.81 0.28  +800 0.85 0.43 0.13.
    from the R phase-2 checkpoint, phase 3 R with `loss.ms_norm` l1 (L_ms an edge-aware total variation, new;
    weight lambda_ms of phase 3 as named; the paper's Eq. 7 squares the gradient):
        l1, ms 4 (the 0.05 rule)  +100: 0.41 0.84 0.28  +200: 0.47 0.78 0.27  +400: 0.46 0.75 0.29  +600: 0.53 0.64 0.29
                                  (best +550: 0.34 0.83 0.35)
        l1, ms 10                 +100: 0.44 0.74 0.35  +200: 0.48 0.73 0.34  +400: 0.56 0.79 0.36  +600: 0.63 0.71 0.36
        l1, ms 20                 +100: 0.59 0.75 0.31  +200: 0.61 0.65 0.38  +400: 0.74 0.71 0.38  +600: 0.70 0.84 0.36
        l1, ms 4, train.lr 1e-4   +100: 0.43 0.84 0.25  +200: 0.39 0.86 0.28  +400: 0.40 0.86 0.28  +600: 0.37 0.84 0.30
        l1, ms 10, train.lr 1e-4  +100: 0.50 0.84 0.24  +200: 0.46 0.83 0.28  +400: 0.50 0.77 0.30  +600: 0.49 0.76 0.32
        l1, ms 10, lambda_mr 1.0, train.lr 1e-4
                                  +100: 0.64 0.77 0.27  +200: 0.57 0.81 0.30  +400: 0.53 0.83 0.33  +600: 0.50 0.84 0.35
          then 600 more steps (--init its last.pt; n1_p3_msl1_10_mr1_lr1e-4_cont)
                                  +800: 0.43 0.87 0.37  +1000: 0.39 0.88 0.38  +1200: 0.36 0.84 0.40
          and 600 more (n1_p3_msl1_10_mr1_lr1e-4_cont2)
                                  +1400: 0.40 0.74 0.41  +1600: 0.38 0.84 0.42  +1800: 0.37 0.79 0.43
                                  (the field still gains slowly: IoU 0.42-0.46 over the last 200 steps)
          from the +1200 weights, 300 steps with lambda_mp 0.5 / 1.0 instead of 0.17 (n1_cont_mp0.5, n1_cont_mp1.0;
          to keep the field off the road): +300 0.35 0.86 0.39 / 0.36 0.86 0.38 (0.17: 0.37 0.85 0.40); with 1.0
          the inliers around a car that are not the car stay at 0.34 while the car's vector shrinks (|v| ratio
          0.62): sparsity does not separate the car from the road under it. Not kept.
          (--diagnose after +1200: car cosine 0.995, |v| ratio 0.85, inlier share 0.57 -- the supervised
          3000-step fit's 0.58 -- with the IoU still 0.40 against its 0.54: 33 % of the inliers around a car
          are not the car, against 4 % for the supervised field (cars without inliers: 15 % and 19 %): the
          car's vector spreads over the road under and beside it, where the depth edge is weak)
        l1, ms 20, lambda_mr 2.0, train.lr 1e-4
                                  +100: 1.09 0.33 0.30  +200: 1.26 0.01 0.47  +300: 1.10 -0.13 0.52 (stopped at +350):
                                  a rigid field the wrong way (the IoU does not see the direction)
        l1, ms 4 + csac_attract 5 +100: 0.73 0.79 0.21  +200: 0.98 0.22 0.01 (collapsed; stopped)
      the paper's L_ms (Eq. 7) at train.lr 1e-4, the same start (n1_p3_lr1e-4), the row to compare the lr 1e-4
      rows with:                  +100: 0.42 0.83 0.22  +200: 0.39 0.85 0.24  +400: 0.37 0.86 0.23  +600: 0.37 0.85 0.24
      phase 2 R with l1 ms 4 from a zero field (n1_msl1_4_400_200): 200: 0.98 0.42 0.00 (R alone: 0.84 0.60 0.11;
      the TV holds the field at zero; stopped): the l1 term belongs to phase 3, on a field that already moves.
      --diagnose: l1 ms 4 lr 1e-4 car cosine 0.997, |v| ratio 0.66, inlier share 0.34 (the paper's L_ms after
      the same schedule: 0.995, 0.68, 0.17): twice the car's pixels on one vector, the mean vector as good.
      l1 ms 10 + lambda_mr 1.0, lr 1e-4: cosine 0.996, |v| ratio 0.94, inlier share 0.48: Eq. 5 pushes the
      foreground back up to the refined magnitude that the total variation shrinks, and the variation keeps
      Eq. 5 from blowing the field up as it does alone (lambda_mr 1.0 without it: EPE ratio 0.96).
      l1 ms 20: cosine 0.995, inlier share 0.56 (the supervised 3000-step fit's 0.58) but |v| ratio 0.16: the
      total variation shrinks the vector (at the truth it costs 0.0023 x lambda_ms, against L_p's gain of 0.028
      from no motion to the truth (`--profile`): above lambda_ms ~ 10 no motion is the cheaper field).
    from the R phase-2 checkpoint, phase 3 R + l1 ms 10 + lambda_mr 1.0 with `loss.mr_gate` photometric (new:
    Eq. 5's foreground term only on pixels where the final warp fits the target better than the rigid warp,
    `objective.photometric_evidence`; the pictures of the ungated field showed the car's vector filling its whole
    box, road included, and static boxes' fields as large as the moving car's):
        lr 1e-4 (n1_p3_msl1_10_mr1_lr1e-4_gate)
                                  +100: 0.43 0.87 0.25  +200: 0.39 0.87 0.30  +400: 0.42 0.80 0.33  +600: 0.44 0.79 0.37
          (ungated, the same row above: +600 0.50 0.84 0.35); continued 600 more (..._gate_cont):
                                  +800: 0.40 0.81 0.43  +1000: 0.42 0.82 0.41  +1200: 0.47 0.77 0.42
          (ungated +800 0.43 0.87 0.37, +1200 0.36 0.84 0.40: the gate reaches the IoU in 600 fewer steps, then
          plateaus at 0.41-0.43)
          --diagnose at +600, gated / ungated: |v| ratio 0.68 / 0.94, inlier share 0.47 / 0.48, inliers around a
          car not the car 0.28 / 0.32, cars without inliers 0.12 / 0.21: fewer boxes lose their consensus to the road
        lr 1e-4, lambda_mr 2.0    +100: 0.50 0.84 0.27  +200: 0.47 0.86 0.33  +400: 0.47 0.84 0.34  +600: 0.53 0.80 0.37
        lr 5e-4 (n1_p3_msl1_10_mr1_gate; ungated at this lr: +600 0.63 0.71 0.36)
                                  +100: 0.40 0.88 0.35  +200: 0.47 0.69 0.40  +300: 0.42 0.78 0.43  +400: 0.49 0.81 0.41
                                  +500: 0.42 0.83 0.41  +550: 0.52 0.73 0.32  +600: 0.65 0.54 0.42 (best +350: 0.48 0.70 0.45;
                                  at this lr the field turns away after +500)
        + `loss.mp_gate` photometric (L_mp only off the evidence), lr 1e-4 (..._gate_mpgate)
                                  +100: 0.43 0.87 0.26  +200: 0.39 0.87 0.30  +300: 0.37 0.86 0.31  +350: 0.43 0.81 0.33
                                  (stopped; mr_gate alone +300 0.37 0.87 0.31, +350 0.42 0.81 0.33): no effect, removed
      `loss.ms_image_edges` (L_ms's weights times exp(-kappa |grad I|), so the field may also change at colour
      edges; tried, removed): kappa 10 +200 0.61 0.82 0.30, +600 0.66 0.84 0.34; kappa 30 +200 0.72 0.81 0.30
      (stopped at +300): no IoU gain, a worse EPE ratio.
      phase 3 R with the gate from a zero field (the paper's L_ms, no phase 2; n1_p3only_gate): 100: 1.01 -0.12
      0.00 (stopped): with a zero field the evidence is 0 everywhere and Eq. 5's background term holds the field.
    the <= 600-step schedule with the gate (R phase 2, then phase 3 R + l1 ms 10 + lambda_mr 1.0 + mr_gate, lr 5e-4):
        400 + 200 (n1_400_200_gate)   400: 0.66 0.81 0.14  500: 0.45 0.86 0.32  550: 0.59 0.79 0.35  600: 0.47 0.77 0.37
          (without the gate, l1 ms 4: 600 0.58 0.57 0.23; R alone 0.45 0.82 0.18)
        300 + 300 (n1_300_300_gate)   300: 0.76 0.46 0.16  400: 0.48 0.86 0.32  500: 0.51 0.84 0.36  600: 0.40 0.88 0.36
          the best 600-step run: EPE ratio and cosine meet the must-show (<= 0.5, >= 0.8), the IoU does not (0.36, 0.6 asked)
    `model.motion_mask` (new: the residual decoder refines a fourth channel, a mask logit m, and the field is
    field x sigmoid(m), Dynamo-Depth's motion mask; the pictures show the field box-shaped, the inliers a blob):
        rung 0, supervised (n0_sup_mask; without the mask: 200 0.52 0.88 0.31, 400 0.50 0.95 0.29, 600 0.41 0.96 0.31)
                                  200: 0.67 0.91 0.22  400: 0.47 0.96 0.40  500: 0.38 0.96 0.43  600: 0.45 0.97 0.42
                                  the network draws the car a third better in 600 steps
        rung 1, R phase 2 600 (n1_p2_600_mask; without: 200 0.82 0.56 0.12, 400 0.52 0.84 0.17, 600 0.55 0.86 0.14)
                                  200: 0.81 0.54 0.09  400: 0.60 0.82 0.11  600: 0.50 0.85 0.12
          then phase 3 R + l1 ms 10 + lambda_mr 1.0 + mr_gate, lr 1e-4 (..._gate_mask)
                                  +100: 0.41 0.86 0.23  +200: 0.47 0.83 0.23  +400: 0.42 0.80 0.26  +600: 0.44 0.77 0.29
                                  (without the mask +600: 0.44 0.79 0.37)
          the same at lr 5e-4 (n1_p3_msl1_10_mr1_gate_mask)
                                  +50: 0.47 0.83 0.26  +100: 0.75 0.28 0.21  +200: 0.72 0.26 0.24 (turned away; stopped)
          the mask lets the supervised fit draw the car faster, but the self-supervised objective does not use it:
          without a term of its own (Dynamo-Depth puts a sparsity loss on its mask) the IoU falls (0.29 against 0.37)
        rung 1, 300 + 300 with the gate, lr 5e-4 (n1_300_300_gate_mask; without the mask 600: 0.40 0.88 0.36)
                                  300: 0.75 0.62 0.18  350: 0.57 0.80 0.25  400: 0.78 0.60 0.19  600: 0.79 0.35 0.21
                                  (the field turns away in phase 3)
    `model.rigid_boxes` (new: one translation per detection box, the mask-weighted mean of the network's field,
    times the mask -- `pipeline.rigid_box_field`, Insta-DM's per-object rigid motion; the pictures of the dense
    field showed a blob over each box, the inliers a ring or a part of it). Phase 2 of R, 600 steps from zero
    (this session's rerun of the plain R command, n1_p2_600, is the row to compare with; it differs from the
    older run above, 600: 0.55 0.86 0.14):
        R (n1_p2_600)                       200: 0.89 0.53 0.08  400: 0.60 0.77 0.16  600: 0.43 0.89 0.16
        + rigid_boxes, motion_mask          200: 0.77 0.38 0.35  400: 0.76 0.59 0.41  600: 0.46 0.83 0.45
          (n1_p2_600_rigid_mask; --diagnose at 600: car cosine 0.91, |v| ratio 0.52, inlier share 0.49, inliers
          around a car not the car 0.24, cars without inliers 0.09)
          three seeds (`train.seed` 0 / 1 / 2; the same data and validation; n1_p2_600_rigid_mask_seed1, _seed2):
                                            600: 0.46 0.83 0.45 / 0.49 0.78 0.36 / 0.46 0.78 0.40 (IoU 0.40 +- 0.04)
          the dense R field with the same seeds (n1_p2_600_seed1, _seed2):
                                            600: 0.43 0.89 0.16 / 0.49 0.85 0.17 / 0.48 0.88 0.14 (IoU 0.16 +- 0.01)
        + rigid_boxes, no mask              100: 0.96 0.11 0.44  200: 0.79 0.36 0.49  400: 0.61 0.87 0.50  600: 0.52 0.81 0.53
          (n1_p2_600_rigid: every pixel of a box on one vector, so every box pixel is an inlier and the IoU is the
          box's whenever the box moves at least MIN_MOTION, whatever the direction: 0.44 at step 100 with a
          cosine of 0.11. The control row, not a segmentation)
        + rigid_boxes, motion_mask, lambda_mp 0.5 (n1_p2_600_rigid_mask_mp0.5)
                                            200: 0.73 0.62 0.39  400: 0.61 0.79 0.42  600: 0.48 0.82 0.49
        + rigid_boxes, motion_mask, 300 of phase 2 then 300 of phase 3 with l1 ms 10, lambda_mr 1.0 and the gate
          (n1_300_300_rigid_mask)           300: 0.75 0.80 0.34  400: 0.86 0.54 0.41  600: 0.74 0.72 0.48
        + rigid_boxes, motion_mask, l1 ms 10 in phase 2 (n1_p2_600_rigid_mask_msl1_10)
                                            100: 1.00 0.21 0.00 (stopped): the total variation holds the field at zero,
                                            as it does the dense one
        rigid_boxes + motion_mask continued 600 steps of phase 2 (--init its last.pt; n1_p2_600_rigid_mask_cont)
                                            +100: 0.45 0.79 0.47  +300: 0.47 0.84 0.45  +450: 0.41 0.85 0.50  +600: 0.36 0.85 0.53
        then phase 3 (the paper's lambda_mr 0.2 with R's mp 0.17 and g 30) 300 steps from the 1200-step weights
          (n1_rigid_mask_1200_p3)           +150: 0.36 0.86 0.59  +300: 0.35 0.86 0.59
          -- not a segmentation: the pictures show |T_res| a hard rectangle in every box, parked cars' boxes
          included, and `motion_static_ratio` (new: mean |T_res| on the static pixels inside the boxes over the
          moving cars' mean true motion; 0 for no motion and for the truth) rises to 0.19 from 0.07 before phase 3.
          A likely reason (not measured apart): with one vector per box both of Eq. 5's sets hold multiples of the
          same vector, the background's refined vector is the fast one as soon as most of the box moves, and then
          Eq. 5 only pushes up -- the mask to 1 on the whole box, which is what the IoU rewards (box alone 0.62).
        the same with `loss.mr_gate` photometric (n1_rigid_mask_1200_p3_gate): +150 0.33 0.87 0.53, static ratio 0.07
          (0.07 before): the gate keeps Eq. 5 off the pixels that do not show motion, the boxes are not filled, and
          the IoU stays at the 1200-step field's. With lambda_g 1 (the paper's) instead of 30 in that phase 3
          (n1_rigid_mask_1200_p3_gate_g1): +150 0.44 0.84 0.49, +300 0.42 0.85 0.52, static ratio 0.07: the
          truth is then cheaper than the spread field (below), yet L_p does not cut the mask either, and the EPE
          is worse.
        Why nothing cuts the mask under a car (`--recipe --spread`, true depth and pose, the 24 validation snippets):
          L_p / L_g of no motion 0.2101 / 0.00660, of the truth 0.1822 / 0.00395, of the truth with each moving car's
          mean vector also on the road and background of its tight box 0.1844 / 0.00378. Spreading the car over its
          box costs L_p 0.0022 (8 % of what the truth gains over no motion) and *lowers* L_g; with the recipe's
          lambda_g 30 the box-filled field is the cheaper one (-0.0029), with the paper's lambda_g 1 the truth is
          (by 0.0020). The weight that lets rung 1 learn the motion along the viewing ray also pays for the spread.
        motion_static_ratio of the 600-step checkpoints above: dense R 0.11, rigid without mask 0.11, rigid with
          mask 0.07 (1200 steps: 0.07)
        `loss.mask_l1` (L_mp plus lambda x the mean motion mask, Dynamo-Depth's mask sparsity; tried, removed): from
          zero, 0.1 or 1.0 keep the field at zero (200: 1.00 0.07 0.00; stopped); continued from the 600-step
          weights with 1.0 (n1_rigid_mask_cont_ml1): +100 0.44 0.83 0.46, +300 0.50 0.84 0.44 (without: 0.47 0.84
          0.45): no effect on the road under the cars
      the <= 600-step schedules with rigid_boxes + motion_mask and phase 3 with R's mp 0.17 and g 30 (the paper's lambda_mr
      0.2; the static ratio at the end in brackets):
        400 + 200 (n1_400_200_rigid_mask)         400: 0.76 0.59 0.41  500: 0.43 0.81 0.58  600: 0.46 0.77 0.55 [0.17]
        300 + 300 (n1_300_300_rigid_mask_p3)      400: 0.76 0.64 0.52  500: 0.57 0.74 0.53  600: 0.55 0.74 0.56 [0.16]
        400 + 200 with mr_gate (n1_400_200_rigid_mask_gate)
                                                  500: 0.46 0.81 0.45  550: 0.56 0.76 0.39  600: 0.44 0.82 0.43 [0.07]
        (the first two fill their boxes, as above; with the gate the IoU is that of phase 2 alone)
      rung 0 with the mask logit times 10 before its sigmoid (a sharper mask; an out-of-repo edit, n0_sup_rigid_mask_s10):
                                            200: 0.73 0.22 0.22  400: 0.63 0.16 0.25  600: 0.63 0.23 0.24 (worse; not kept)
      rung 0 (supervised) with rigid_boxes and motion_mask (n0_sup_rigid_mask; with the mask alone 600: 0.45 0.97 0.42)
                                            100: 0.78 0.84 0.53  200: 0.42 0.90 0.48  400: 0.40 0.92 0.51  600: 0.44 0.93 0.47
      The rigid field meets the EPE ratio and cosine targets in 600 steps with a moving IoU of 0.45-0.49 (the dense
      field's 0.16 after the same phase 2, 0.36-0.37 after the best 600-step schedules above), but the pictures show
      why: the mask fills most of each moving box (road under the car included) and leaves the static boxes near
      zero, so the IoU is bounded by the box's 0.62, which it does not reach, and it is not above the Otsu
      foreground's 0.63 either. Motion along the road plane under a car is invisible to L_p (no texture) and to
      L_g (the moved pixel lands on the same plane at the depth it predicts), so nothing but sparsity cuts the
      mask there; lambda_mp 0.5 moves the IoU by less than its step-to-step spread (+-0.05).
    rung 3, the CPU preset's schedule, R + ms_norm l1, lambda_ms 10, lambda_mr 1.0 in phase 3 (lr 5e-4, the demo's;
      n3_demo_recipe_msl1_10_mr1): end of phase 2 0.99 0.26 0.01, after phase 3 1.21 -0.13 0.26 (Otsu 0.33; depth
      AbsRel 0.34): the rung-1 gain does not reach the full pipeline, whose depth is the limit (below).
      The same with `loss.mr_gate` photometric (n3_demo_recipe_msl1_10_mr1_gate): end of phase 2 0.99 0.26 0.01,
      after phase 3 1.14 -0.10 0.11 (Otsu 0.33; depth AbsRel 0.30, objects 0.73): no gain either.
    rung 3, the CPU preset's schedule (250 + 100 + 50), R + rigid_boxes + motion_mask (n3_demo_rigid_mask): end of phase 2
      1.00 -0.04 0.04, after phase 3 1.02 -0.26 0.34 (Otsu 0.31; depth AbsRel 0.46); R + rigid_boxes without the
      mask (n3_demo_rigid): 1.00 -0.08 0.00, then 1.01 -0.34 0.01 (Otsu 0.33; AbsRel 0.44): the field does not
      leave zero in phase 2 and phase 3 turns it the wrong way, as the dense field does; no gain.
    rung 3, the CPU preset's schedule (250 + 100 + 50), R + csac_attract 5 (n3_demo_recipe_attract5): end of phase 2
      1.00 0.27 0.06 (step 350), after phase 3 1.02 -0.14 0.55 (Otsu 0.33, box 0.62, true field 0.59; depth
      AbsRel 0.32): the IoU passes the Otsu foreground while the field points the wrong way. A rigid field per
      box is all the moving-car IoU asks for (it does not score the motion, nor static boxes that move): read
      the IoU only next to the EPE ratio.

Where the moving IoU is lost (`--diagnose CKPT`, validation pairs (t+1, t), 67 moving cars):

    checkpoint                          car cosine  |v| ratio  inlier share  fg not car  Eq.5 alive fg/bg  saturated fg/bg
    rung 1, R 600 + phase 3 600         0.995       0.68       0.17          0.23        0.23 / 0.10       0.43 / 0.11
    rung 0, supervised 600 steps        0.996       0.35       0.32          0.23        0.18 / 0.10       0.50 / 0.08
    rung 1, R, 3000 steps in all        0.994       0.93       0.21          0.23        0.19 / 0.11       0.44 / 0.13
    rung 0, supervised 3000 steps       0.998       0.64       0.58          0.23        0.19 / 0.13       0.42 / 0.12

(medians over cars; "fg not car": share of the boxes' Otsu foreground that is road or background; "alive":
share of pixels where Eq. 5's gradient is at least 0.3 of its peak; "saturated": relative gap above 0.5,
where the sigmoid is flat.) Each car's mean predicted vector points the right way and has two thirds of
the true length, but only a sixth of the car's pixels lie within Eq. 3's 20 % of the best hypothesis: the
field is a smooth blob over the box, highest at the car's centre (even the L2 fit draws one; its inliers
form a ring where the blob crosses the refined magnitude). Eq. 5 cannot flatten it: its sigmoid passes a
gradient only near the refined magnitude (23 % of the fg pixels, 10 % of the bg ones), a quarter of the
fg set it raises is road under the car, a larger lambda_mr blows the field up (EPE ratio 0.94) and a larger
lambda_ms blurs it further. Wider refinement blocks do not sharpen the supervised field either, so the
fine decoder's width is not what limits it; training time does: the supervised field's IoU climbs from
0.27 (500 steps) to 0.54-0.56 (2500-3000 steps). The self-supervised field does not follow: over 3000 steps
its IoU stays at 0.19-0.22 while its mean vector per car becomes better than the supervised one's (length
0.93 of the truth against 0.64) -- it is not rigid on the car (21 % of a car's pixels are inliers, against 58 %
for the supervised field at the same EPE ratio, 0.3). Without L_p the field learns as fast (L_g carries it):
nothing in the objective asks for one vector per car, and Eq. 5, which should, saturates. A term that pulls a
box's foreground inliers to their refined vector without saturating (`loss.csac_attract`, above) lifts the
IoU to 0.26-0.36 in 200-400 steps. Rung 1's IoU: at most 0.45 with a dense field (`mr_gate`, above), 0.45-0.49
within 600 steps with `model.rigid_boxes` and its mask (one vector per box; the mask still fills most of the box);
the must-show asks 0.6 in 600 steps (CSAC on the true field 0.80, box alone 0.62): not reached.

Which cars the rigid field loses (`--diagnose` by size and direction; 53 moving cars with a box, CSAC on the true
field beside; the rigid rows of this block use the owned-pixel mean of `rigid_box_field`, except the first):

    rung 1, 600 steps of R phase 2 + rigid_boxes + motion_mask   EPE cos IoU      approaching (29 cars)   receding (24)
                                                                                  IoU   median cosine      IoU   cosine
    mean over every box pixel (n1_p2_600_rigid_mask, a rerun)      0.42 0.78 0.50     0.25  -0.98              0.78  1.00
    mean over the pixels the box owns (n1_p2_600_rigid_own)        0.49 0.81 0.41     0.14  -0.98              0.74  1.00
      (kept: an occluded part belongs to the occluder; its IoU lies in the old mean's seed range, 0.36-0.50)
      + lambda_g 100 (n1_p2_600_rigid_g100)                        0.56 0.80 0.41     0.17  -0.99              0.70  1.00
      + loss.box_balance (tried, reverted; n1_p2_600_rigid_balance) 0.64 0.86 0.35    0.05  -0.79              0.72  1.00
      + model.depth_input log (tried, reverted; ..._logdepth)      0.48 0.78 0.42     0.11  -0.98              0.80  1.00
      + lambda_p 0 (L_g alone; n1_p2_600_rigid_nolp)               0.55 0.80 0.44     0.24  -0.99              0.68  1.00
      + model.rigid_unmasked_gradient (tried, reverted; ..._unmasked) 0.52 0.76 0.45    0.23  -0.95              0.72  1.00
      + data.snippet_length 5 (sources 1 and 2 frames away; its own
        validation snippets, box alone 0.61; n1_p2_600_rigid_s5)    0.44 0.78 0.47     0.20  -0.98              0.79  1.00
      continued 600 steps (1200 in all; n1_p2_600_rigid_own_cont)  0.40 0.81 0.48     0.20  -0.98              0.83  1.00
    rung 0, supervised, 300 steps (n0_sup_rigid_mask_300)          0.43 0.93 0.51     0.40   0.99              0.64  1.00
    the dense R field, 600 steps (n1_p2_600_dense, a rerun)        0.43 0.84 0.17     0.11  -0.09              0.25  1.00
      (by size its 50-150 px cars point the right way, median cosine 0.88, where the rigid field's point back, -0.97)
    CSAC on the true field                                          --                0.69                     0.93

By size the same split shows (n1_p2_600_rigid_mask): cars under 50 pixels 0.12 (truth 0.42), 50-150 px 0.37
(0.80), 150-400 px 0.67 (0.91), over 400 px 0.67 (0.93): the big cars beat their box (0.65) and most of the loss
is the small ones, which are mostly the approaching ones (median 83 px against 184 px; in the training streets 252
of the 452 moving cars with a box approach, 61 % of those cars' pixels). Car by car (the 1200-step weights): the
approaching cars nearer than about 15 m (over 200 px) point the right way (-0.24 to -0.96 m along the optical
axis, truth -0.67 to -1.17 m); every one farther (17-34 m, 30-111 px) gets +0.11 to +0.36 m, the sign of the
receding cars, where L_g is above zero's (e.g. 0.050 against 0.046) and the truth's far below (0.004-0.021). The
objective is not what fails: on the validation pairs (t+1, t) the learned field costs 0.3406 (lambda_p L_p +
lambda_g L_g + L_ms + lambda_mp L_mp), the same field with the truth on the approaching cars 0.3313, and with the
field of their boxes negated 0.4319; at a field of -0.15 times the truth on every moving car (the learned state)
the gradient of the objective points the approaching cars' t_z the right way for all of them (83 % with the vector
on the whole box), but its length per box is a quarter of a receding car's (1.1e-2 against 4.1e-2; the same per
pixel) and its cosine with the truth 0.22 (0.45 for the receding ones). The supervised fit turns them the right
way within 300 steps. The motion mask follows the vector (the 1200-step weights): on the approaching cars under
150 px it is 0.25 (0.42 on the rest of their boxes) and the network's field under it points back (median cosine
-0.92); on the receding cars 0.93. A pixel whose mask is off no longer moves its box's vector (the gradient of
`w_p v_k` in `v_k` is `w_p`), which could lock a wrong start in; but letting every owned pixel teach the vector as
if its mask were 1 (`model.rigid_unmasked_gradient`, tried and reverted) lifts that mask to 0.50 and leaves the
vectors pointing back (median cosine -0.95; 600 steps 0.52 0.76 0.45). The dense field, whose pixels each learn
from their own gradient, points the 50-150 px cars the right way; one vector per box pools the whole box's
gradient, road and background included. So descent does not get there: the far cars' few pixels carry a weak,
noisy gradient, the network settles on "a car moves away with the camera" for every small box, and neither a
larger lambda_g, nor L_g alone, nor weighting every box equally (`loss.box_balance`), nor log-depth inputs (a far
car's 5 % depth change then reads as a near one's), nor sources two frames away (twice the motion), nor 600 more
steps change it. Not kept either (never committed): `model.hard_mask`, the mask rounded to 0/1 in the forward pass
with the soft product's gradient (a straight-through estimator), so that all of a car's pixels carry one vector:
0.61 0.54 0.43 against 0.42 0.78 0.50 (the 150-400 px cars 0.52 against 0.67); with the straight-through gradient
on the mask alone, the field died at zero within 50 steps.

Telling a far car which way it moves (600 steps of R phase 2 + rigid_boxes + motion_mask, seed 0 unless said;
approaching / receding as above; "length": the median ratio of a car's mean predicted to its mean true vector):

    rung 1                                                          EPE cos IoU      approaching         receding
                                                                                     IoU  cos   length   IoU  length
    the owned-pixel mean (n1_p2_600_rigid_own; the baseline)        0.49 0.81 0.41   0.14 -0.98 0.18     0.74 0.79
      seed 1 (n1_p2_600_rigid_own_seed1)                            0.52 0.80 0.39   0.11 -0.98 0.19     0.72 0.93
      + model.residual_depth pixel (the raw field times each        0.43 0.84 0.46   0.24 -0.90          0.74
        pixel's own depth; tried, reverted; ..._pixdepth) seed 1:   0.54 0.81 0.39   0.12 -0.98 0.24     0.72 0.96
      + loss.box_search 0.1 (tried, reverted; ..._search01)         0.60 0.84 0.42   0.20 -0.58 0.18     0.69 0.76
        seed 1 (..._search01_seed1)                                 0.48 0.84 0.40   0.14 -0.67          0.71
      + loss.box_search 1.0 from a zero field (..._search1), and    the field stays at zero: EPE ratio 1.00,
        its "sign" mode (..._searchsign; both stopped)              IoU 0.00 at step 300
      600 steps of the baseline, then 300 with box_search 1.0       0.49 0.86 0.38   0.14 -0.33          0.68
        (n1_p2_600own_then300search; the same 300 without: 0.44 0.83 0.44)
      + train.lr_decay 0.1 (lr falls by a half cosine to 5e-5;      0.55 0.81 0.39
        tried, reverted; n1_p2_600_rigid_decay)
      + lambda_ms 0 (n1_p2_600_rigid_ms0)                           0.55 0.82 0.37   0.11 -0.96 0.12     0.69 0.56
      + lambda_mp 0 (n1_p2_600_rigid_mp0)                           0.55 0.79 0.42   0.16 -0.97 0.18     0.73 0.75
    dense (residual_in_boxes) + mask 300 steps, then rigid 300      0.55 0.84 0.43   0.21 -0.95          0.69
      (n1_p2_300_dense_mask, then --init; n1_p2_300dense_300rigid)

`loss.box_search` (tried, reverted) used what one vector per box allows, a search where descent fails: keep v_k's
x and y, try 13 values of its z (-3 to 3 times the batch's mean ego translation) on the pixels the box owns, take
the one with the lowest lambda_p x (L_p's L1 part) + lambda_g x D_diff, and pull v_z to it (L1 in units of the ego
translation; "sign": only across zero). With the baseline's x and y (its 600-step weights) the search gives the
true sign for 89 % of the approaching cars under 150 px (the network: none of them) and lies a median 0.17 m from
their true t_z (the network 1.54 m); with x = y = 0, 63 % (68 % with SSIM in the cost, which on 13 candidate
images would cost more than the step). In training it costs 1.4 x a step, turns the approaching cars' median
cosine from -0.98 to -0.58 / -0.67 (seeds 0 / 1) and leaves their IoU where it was (0.20 / 0.14). From a zero
field, at weight 1, its targets (noisy while x and y are still zero) hold the field at zero. The IoU does not
follow the cosine because what the approaching cars lack is length: a car counts as moving only where its
box's refined motion is at least 0.1 m, and the approaching cars move 0.18 of their true length (the receding
ones 0.79-0.93). The motion terms do not shorten them: without L_ms they are shorter still (0.12), without L_mp
the same (0.18). The mask does (a probe of `MotionNet.residual_parts` on the validation cars, the baseline's
weights): the approaching cars over 150 px carry a box vector of 0.99 m (truth 1.17 m, cosine 1.00), but their mask
on the car is 0.36, so they move 0.30 m; the receding cars' mask is 0.94. Under 150 px both fail: mask 0.26, vector
0.47 m pointing back. With the search the mask on those rises to 0.67 and their |T_res| stays at 0.19 m.

Searching instead of descending (`model.box_search`, kept as an option, off by default): the same search in the
forward pass. Each rigid box's v_z is the cheapest of the 13 values under |I2 - I_hat|_1 + 100 x D_diff of the
final warp on the pixels the box owns (100: the recipe's lambda_g 30 over lambda_p gamma1 0.3), in training and
at inference (validation runs it too); v_x, v_y and the mask are the network's and learn by descent, v_z has no
gradient. A step costs about 1.4 x. Tried beside it on the baseline and removed: `model.mask_peak` (each box's
mask divided by its largest value, so that the mask cannot shorten a car) 0.75 0.58 0.37 at step 400 (stopped;
the baseline there 0.62 0.78 0.36), `loss.min_source` (L_p and L_g count each target pixel only in its cheaper
pair, Monodepth2's minimum reprojection, against the road beside an approaching car that the next frame hides)
0.75 0.58 0.33 at step 300 (stopped; baseline 0.66 0.76 0.34). A probe of the baseline found the mask on that
road no higher where the next frame hides it (0.44) than where it does not (0.42).

    rung 1, R phase 2 + rigid_boxes + motion_mask      step 0           200              400              600
    + model.box_search (n1_p2_600_rigid_bsearch_s0)    0.58 0.92 0.56   0.31 0.91 0.56   0.30 0.92 0.55   0.28 0.92 0.61
      seed 1 (n1_p2_600_rigid_bsearch_s1)              0.58 0.93 0.57   0.27 0.92 0.58   0.36 0.89 0.50   0.35 0.91 0.58
      300 steps, then 300 of phase 3 (lambda_mr 0.2,   phase 3 +100: 0.27 0.92 0.57, +300: 0.27 0.92 0.58
        mp 0.17, g 30; n1_bs300_p3_300)
      ... with loss.mr_gate photometric               phase 3 +100: 0.33 0.94 0.53, +300: 0.31 0.94 0.56
        (n1_bs300_p3_300_gate)
      + lambda_mp 0.5 in phase 2 (stopped at 250;      0.32 0.93 0.57 at step 250, 0.31 0.92 0.57 at 200
        n1_p2_600_rigid_bsearch_mp05)

    --diagnose at step 600, seeds 0 / 1              approaching          receding             cars under 50 px
                                                     IoU   cos   length   IoU   cos   length   IoU   length
    baseline (n1_p2_600_rigid_own, ..._seed1)        0.14 -0.98  0.18     0.74  1.00  0.79
                                                     0.11 -0.98  0.19     0.72  1.00  0.93
    + model.box_search                               0.46  0.99  0.59     0.79  1.00  0.80     0.26  0.29
                                                     0.38  0.99  0.35     0.82  1.00  0.78     0.13  0.22

Step 0 is the search alone on the untrained network (x = y near 0, mask near 0.5): with the true depth, D_diff
reads a box's motion along the optical axis directly, and the EPE ratio is 0.58 before any step. Training then
halves the EPE ratio within 50 steps (x, y) and leaves the IoU near the box's (0.50-0.61 over the two runs,
moving by up to 0.10 from one validation to the next): at step 150 the mask is 0.83 on the car and 0.83 on the rest of its box, and by step
600 it is sharper on the big cars (receding IoU 0.79-0.82, their box 0.65), not on the far ones (under 50 px:
0.13-0.26). The rung-1 target (EPE ratio <= 0.5, cosine >= 0.8, IoU >= 0.6 in 600 steps) holds for seed 0 at step
600 (0.28 0.92 0.61), for seeds 1 and 2 on the EPE ratio and cosine (0.35 0.91, 0.28 0.93) but not the IoU
(0.58, 0.59; seed 2 n1_p2_600_rigid_bsearch_s2 was at 0.61-0.62 at steps 500-550).

    rung 3, the CPU preset's schedule (250 + 100 + 50), R + rigid_boxes + motion_mask + box_search    end of phase 2    after phase 3
    seed 0, the paper's phase-3 weights (n3_demo_rigid_bsearch; Otsu 0.33, true field 0.65)   0.74 0.61 0.47    0.95 0.60 0.05
    seed 1, lambda_mp 0.17 in phase 3 (n3_demo_rigid_bsearch_mp017_s1; Otsu 0.34-0.37)        0.87 0.34 0.32    0.81 0.57 0.15
    without box_search (n3_demo_rigid_mask, above; Otsu 0.31)                                  1.00 -0.04 0.04   1.02 -0.26 0.34
    50 steps of phase 3 from seed 0's phase-2 weights (--init .../phase2.pt --set train.phases=[3]):
      lambda_mp 0.17 (static ratio 0.74)  0.80 0.59 0.24     lambda_mr 0           1.00 0.48 0.00
      lambda_mp 0.17, lambda_mr 0         0.98 0.52 0.04     lambda_mp 0.17, g 30  1.04 -0.02 0.37
      lambda_mp 0.17, mr_gate photometric 1.00 0.02 0.00 (seed 1's weights: 1.00 0.04 0.00)
      50 more steps of phase 2 instead    0.82 0.52 0.24

With a learned depth (AbsRel 0.26-0.29 after phase 1, 0.65-0.78 on the cars' pixels) the search reads the cars'
motion along the optical axis less well, and the field that phase 2 leaves (EPE ratio 0.74-0.87, the first below
1.0 at rung 3) is not stable: 50 more steps of phase 2 take seed 0 from 0.74 / 0.47 to 0.82 / 0.24. Phase 3 undoes
it in every variant tried: without lambda_mr the field falls to zero (EPE ratio 0.98-1.00, IoU 0.00-0.04, with
lambda_mp 1.0 or 0.17), with lambda_g 30 (which trains the depth too in phase 3) it turns (cosine -0.02), and
with Eq. 5 on, the parked cars' boxes move (static ratio 0.74, against 0.05 without lambda_mr). The rung-3
target (EPE ratio <= 0.8 and IoU above the Otsu foreground's in the CPU preset's budget) holds for seed 0 at the end of
phase 2 (0.74, 0.47 against 0.33), not after phase 3 in any run.

The mask from the search (`model.search_mask`, with `model.box_owner` depth; both options, off by default). A
probe of n1_p2_600_rigid_bsearch_s0's weights at inference (runs of the validation streets, nothing trained) put
the lost IoU in the mask, not the vectors: the network's box vectors times the *true* moving mask score 0.78
(the network's own mask 0.61, CSAC on the true field 0.80). Two things stood between. (1) Where boxes overlap,
the largest box owns a pixel: 21 % of the visible pixels of the cars under 150 pixels belong to a nearer car's
box and move with it. `model.box_owner` depth gives a shared pixel to the box whose Otsu-foreground mean log
depth is nearest its own (`csac_kernels.owned_rows`): with the true mask 0.78 -> 0.83. (2) Eq. 4 counts a
vector as an inlier only within ~7 % of the hypothesis on every axis (the sum of three relative errors under
0.2), so a soft mask that varies by more than that inside a car splits it: the network's mask (0.83 on the car
and 0.83 on the rest of its box) scores below the box (0.61 against 0.62). `model.search_mask` makes
the mask 0 or 1 from the search's own costs: a box pixel is a seed where the cheapest of the 13 candidate warps
costs at least `SEARCH_MARGIN` (0.3, in the search's cost: the L1 error plus 100 x D_diff) less than the warp
with no object motion (one more warp), and every pixel of the box joins the seeds or the rest, whichever has the
nearer mean log depth (`box_search.depth_groups`: Assumption 1 seeded by the warp; a textureless car body shows
its motion nowhere). Probe, inference only (EPE ratio / cosine / IoU): the seeds alone at margin 0 / 0.1 / 0.2 /
0.3 / 0.5: IoU 0.66 / 0.69 / 0.71 / 0.71 / 0.71 but cosine 0.80 / 0.79 / 0.78 / 0.78 / 0.77 (the seeds miss 10 %
of the car pixels, which then do not move); with the depth groups at margin 0.1 / 0.3 / 0.5 / 1.0 / 2.0:
0.26 0.88 0.65 / 0.26 0.88 0.67 / 0.26 0.88 0.67 / 0.26 0.88 0.66 / 0.32 0.81 0.61; seeds from the box's chosen
vector instead of the cheapest candidate: 0.32 0.82 0.65; the seeds of the depth groups kept off depth edges
(3 x 3 log-depth range >= 0.1): 0.27 0.87 0.70. The network's mask multiplied by the seeds: IoU 0.62 (soft again).

    rung 1, R phase 2 + rigid_boxes + motion_mask + box_search       step 0           200              400              600
    + model.box_owner depth (n1_bs_owndepth_s0; stopped at 350)      0.58 0.90 0.61   0.34 0.92 0.60   350: 0.34 0.95 0.62
    + model.search_mask, seeds only (n1_bs_smask_s0; stopped)         0.40 0.74 0.68   100: 0.41 0.76 0.69
    + model.search_mask with the depth groups (n1_bs_smaskd_s0)       0.26 0.89 0.65   0.26 0.90 0.65   0.26 0.91 0.65   0.27 0.89 0.65
      seed 1 (n1_bs_smaskd_s1)                                        0.25 0.92 0.66   0.26 0.91 0.65   0.25 0.91 0.65   0.25 0.91 0.65
      seed 2 (n1_bs_smaskd_s2)                                        0.25 0.92 0.65   0.25 0.92 0.65   0.25 0.92 0.64   0.26 0.92 0.65
      seed 0, seeds also off depth edges (3 x 3 log-depth range        0.28 0.87 0.64   50: 0.28 0.88 0.64 (stopped; a switch in
        < 0.1; not in the library)                                                       the working copy only)

Every validation of the three runs lies within 0.25-0.35 / 0.81-0.92 / 0.64-0.66: the rung-1 target (EPE ratio <= 0.5,
cosine >= 0.8, IoU >= 0.6 in 600 steps, box alone 0.62) holds from step 0 to 600. Step 0 is again the search
alone (the network's x, y near 0); training changes little, because nothing but v_x and v_y is left for descent
to learn. `--diagnose` at step 600 (seed 0): IoU 0.56 on the cars under 50 px (0.13-0.26 before), 0.59 on the
approaching cars (0.38-0.46), 0.73 on the receding ones (0.79-0.82), length ratio 0.78 / 0.81 (0.35-0.59 /
0.78-0.80), median cosine 0.99 / 1.00. Parked cars still move: in the probe 0.56 of their pixels carry motion
(the network's mask: 0.996), a nearer parked car mostly along its outline, where the bilinear samples of D1 mix its depth with
the background's and a candidate lowers D_diff.

    rung 3, the CPU preset's schedule, R + rigid_boxes + motion_mask + box_search     end of phase 2     after phase 3
    + box_owner depth + search_mask, seed 0 (n3_smaskd_s0; Otsu 0.33-0.34)       0.87 0.41 0.50     0.78 0.48 0.52
      seed 1 (n3_smaskd_s1; Otsu 0.34-0.38)                                      0.86 0.32 0.53     0.78 0.41 0.51
      seed 0 from scratch, the whole schedule (n3_demo_smaskd_s0)                0.87 0.41 0.50     0.78 0.48 0.52
      seed 0, lambda_mp 0.17 in phase 3 (n3_smaskd_p3_mp017_s0, --init phase2)   0.87 0.41 0.50     0.76 0.53 0.52
      seed 2 from scratch (n3_demo_smaskd_s2; Otsu 0.34-0.36)                   1.11 0.18 0.47     0.94 0.22 0.43

(Both from the phase-1 weights of n3_demo_rigid_bsearch and n3_demo_rigid_bsearch_mp017_s1, `--init
.../phase1.pt --set train.phases=[2,3]`: phase 1 runs no residual branch, so it is the same 250 steps.) With the
mask the search's, phase 3 (the paper's phase-3 weights) no longer undoes the field: where L_mp shrank the
network's mask to zero (EPE ratio 0.95-1.00 after phase 3 before), it now has only v_x and v_y to shrink, and
the EPE ratio falls in phase 3 (0.86-0.87 -> 0.78). The rung-3 target (EPE ratio <= 0.8, IoU above the Otsu
foreground's) holds after phase 3 for seeds 0 and 1, by 0.02 on the EPE ratio, and not for seed 2 (0.94, IoU 0.43
against 0.36): its phase 1 left the cars' depth worse (AbsRel on their pixels 0.92, against 0.65-0.78), and the
search reads a car's motion from its depth. The boxes of the parked cars move
(static ratio 0.68, against 0.08 on rung 1): with a learned depth (AbsRel 0.26-0.29) the search's costs are
noisier everywhere.

Rung 3's third seed, measured first. A probe of the phase-1 weights at inference (each car's median depth over
the truth's, after the whole image's median scaling; 86 parked, 29 approaching, 24 receding cars of the validation
streets): seed 2 puts the parked cars 1.42 x too far, the approaching 1.54 x, the receding 2.19 x (the static
scene's explanation of a car driving away); seed 0 1.15 / 1.15 / 1.60. At 250 steps the lite DepthNet has not
found the cars at all (its depth map is the road, the facades and the sky), the receding car ahead is a hole, and
D_diff, which carries 100 x the weight of the L1 error in the search's cost, then reads the depth network's
errors, not the cars' motion. Phase-1 variants (seed 2; depth AbsRel all / cars after phase 1, then the rung-3
numbers after phase 3):

    rung 3 seed 2, R + rigid_boxes + motion_mask + box_search + box_owner depth + search_mask
    the same (n3_demo_smaskd_s2)                          phase 1 0.305 / 0.917    phase 3: 0.94 0.22 0.43 (Otsu 0.36)
    loss.auto_mask from step 0 (n3_smaskd_am_s2)            the constant depth through phase 1 (AbsRel 0.584; stopped)
    loss.auto_mask from step 100 (n3_am100_s2, --init)      0.354 / 1.014 (stopped)
    lambda_h 0 in phase 1 (n3_p1_h0_s2)                     the constant depth (0.584 at step 100; stopped)
    loss.height_depth foreground (n3_hfg_s2)                0.326 / 0.892    phase 2: 0.96 0.19 0.43, phase 3: 0.85 0.35 0.49 (Otsu 0.34)
      seed 0 (n3_hfg_s0)                                    0.315 / 0.772    phase 2: 1.19 -0.01 0.53, phase 3: 0.87 0.37 0.50 (Otsu 0.31)
    ... + lambda_h 1.0 in phases 1 and 3 (n3_hfg_h1_s2)     0.343 / 0.768    phase 2: 0.98 0.16 0.50, phase 3: 1.03 0.07 0.48
    train.epochs [4, 2, 2] (200 + 100 + 100; n3_smaskd_422_s2) 0.294 / 0.790  phase 2: 0.97 0.22 0.50, phase 3: 0.87 0.37 0.50 (Otsu 0.33)
    train.lr 1e-3 (p1lr1e3_s2, phase 1 only)                0.408 / 0.514 at step 50, 0.528 / 0.520 at 100, 0.692 / 1.114 at 150 (stopped)
    phase 1 for 750 steps (p1long_s2)                       0.252 / 0.801 at 500, 0.240 / 0.791 at 750; at 500 the cars still
                                                            1.36 / 1.44 / 1.69 x too far (parked / approaching / receding)
    (the last two: phase 1 alone, `Trainer(rung_config(3, data, out, {1: steps, 2: 0}, 50, RECIPE + [...])).fit()`)

`loss.height_depth` foreground (a departure, off) takes L_h's object depth from the box's Otsu foreground instead
of every box pixel: at the true depth the box mean is a median 1.10 x f_y H / h on the ladder's streets (road and
facade inside the box), the foreground's 1.02. It halves the depth's scale error after phase 1 (median gt / predicted
1.52 -> 1.24 on seed 2, 1.30 -> 1.08 on seed 0) but not the cars' error against the road (parked 1.37 / 1.22 x),
and the rung-3 numbers go one way on seed 2 and the other on seed 0: not kept.

The search's weights are what mattered. The same phase-2 and phase-3 weights at inference, with the cost's
weight on D_diff (`model.search_weight`, default 100) and the mask's margin (`model.search_margin`, default
0.3, in the cost's units) changed (EPE ratio / cosine / IoU):

    weights                          100, 0.3           30, 0.1           10, 0.03          10, 0.01          3, 0.01           1, 0.003          0, 0.005
    seed 2 after phase 2             1.10 0.21 0.49     1.06 0.21 0.47    0.99 0.25 0.49    0.99 0.26 0.52                                        0.87 0.48 0.42
    seed 0 after phase 3             0.78 0.48 0.52                       0.69 0.53 0.51                      0.62 0.65 0.52    0.63 0.72 0.53    0.71 0.59 0.43
    seed 2 after phase 3             0.94 0.23 0.43                       0.82 0.39 0.49                      0.67 0.64 0.51    0.64 0.72 0.54    0.70 0.62 0.46
    rung 1 seed 0, after 600 steps   0.27 0.89 0.65                       0.26 0.90 0.65                      0.33 0.83 0.62

With the margin left at 0.3, seed 2's phase-2 weights at weight 30 / 10 / 0 score 1.05 0.17 0.17 / 0.99 0.12 0.12 /
0.94 0.28 0.09 (the margin, in the cost's units, then leaves few seeds); after phase 3, weight 0 with margin 0.01
scores 0.72 0.57 0.37 (seed 0) and 0.70 0.61 0.42 (seed 2), weight 3 with margin 0.03 0.65 0.59 0.46 and 0.71 0.56
0.45. With the true depth (rung 1) D_diff
reads a box's motion along the optical axis directly and a large weight is right; with a depth that has not
found the cars the photometric error must lead. Trained with `model.search_weight` 3 and `model.search_margin`
0.01 (phases 2 and 3 from the phase-1 weights above, `--init .../phase1.pt --set train.phases=[2,3]`):

    rung 3, the CPU preset's schedule, R + rigid_boxes + motion_mask + box_search + box_owner depth + search_mask
    + search_weight 3, search_margin 0.01      phase 2 step 0 (the search alone)   end of phase 2     after phase 3
    seed 0 (n3_gw3_s0; Otsu 0.33-0.34)         0.79 0.52 0.45                      0.67 0.58 0.48     0.62 0.72 0.50
    seed 1 (n3_gw3_s1; Otsu 0.34-0.37)         0.70 0.63 0.49                      0.71 0.71 0.56     0.67 0.64 0.53
    seed 2 (n3_gw3_s2; Otsu 0.34)              0.84 0.60 0.52                      0.83 0.51 0.50     0.78 0.56 0.51
    seed 2 from scratch, the whole schedule with the options as --sets (n3_demo_sw3_s2): the same numbers at every
      validation (phase 1 runs no search), 0.83 0.51 0.50 and 0.78 0.56 0.51

    rung 1, R phase 2 + the same options and weights, 600 steps (n1_bs_sw3_s0)     step 0: 0.33 0.83 0.63    200: 0.36 0.83 0.61
      400: 0.35 0.85 0.63    600: 0.33 0.84 0.62 (every validation 0.27-0.36 / 0.82-0.90 / 0.61-0.63; at weight 100: 0.27 0.89 0.65)

The rung-3 target (EPE ratio <= 0.8, IoU above the Otsu foreground's, after the CPU preset's schedule) holds on all three
seeds, seed 2 by 0.02, and rung 1 keeps its target with the same weights (the demo itself with all of it, its 5
training streets and 1 validation street, `dacsac-lite demo --set ...`: EPE ratio 0.94, cosine 0.41, IoU 0.56,
Otsu 0.32, depth AbsRel 0.21, 857 s beside other jobs, 699 s of CPU, with the search warping only box pixels;
its nearest moving car's field points the wrong way).
The weights 3 and 0.01 were chosen on these validation streets. On held-out streets (`--test`: 12 streets of a
seed never used to choose a setting, 96 snippets, the phase-3 weights at inference; box alone 0.62 on each) the
EPE ratio / IoU / Otsu of seeds 0, 1, 2 are

    trained with 3, 0.01 (n3_gw3_s0, n3_gw3_s1, n3_demo_sw3_s2), run at 3, 0.01
      streets of seed 11                                         0.80 0.50 0.32    0.73 0.53 0.35    0.81 0.52 0.33
      streets of seed 12                                         0.71 0.52 0.33    0.68 0.52 0.35    0.70 0.54 0.33
      streets of seed 13                                         0.83 0.53 0.32    0.80 0.53 0.35    0.82 0.52 0.34
    trained with the defaults (n3_demo_smaskd_s0, n3_smaskd_s1, n3_demo_smaskd_s2), run at 100, 0.3
      streets of seed 11                                         1.09 0.52 0.32    1.11 0.51 0.36    1.12 0.48 0.34
      streets of seed 12                                         1.04 0.54 0.33    0.96 0.51 0.37    1.02 0.48 0.35
      streets of seed 13                                         1.12 0.52 0.33    1.05 0.50 0.37    1.06 0.49 0.35

    python benchmarks/bench_motion_ladder.py --rung 3 --recipe --set model.rigid_boxes=true --set model.motion_mask=true --set model.box_search=true --set model.box_owner=depth --set model.search_mask=true --set model.search_weight=3 --set model.search_margin=0.01 --test-seed 12 --name test_n3_sw3 --test runs/ladder/n3_gw3_s0/phase3.pt runs/ladder/n3_gw3_s1/phase3.pt runs/ladder/n3_demo_sw3_s2/phase3.pt

so on 36 held-out streets the search's weights take the EPE ratio from 0.96-1.12 to 0.68-0.83 (mean of the three
street sets 0.78 / 0.74 / 0.78), the IoU stays above the Otsu foreground's everywhere, and the EPE target (<= 0.8)
holds in 5 of the 9 seed-and-street-set pairs, the others missing it by 0.001-0.03. (An earlier probe on 4 streets of
seed 11, the first 4 of the 12 above: 0.78 / 0.78 / 0.89.) The parked cars move less (static ratio 0.37-0.43,
against 0.59-0.68 with the defaults, on the ladder's streets).
Every validation of the three runs: EPE ratio 0.62-0.91, IoU 0.45-0.56.

Rungs 2 and 3 (phase 1 of 250 steps first, the CPU preset's; then 400 steps of phase 2 and 200 of phase 3):

    rung 2 (true pose), R: phase 1 leaves the depth at the constant solution (AbsRel 0.584, a constant's
        0.584): with metric poses and the initial ~0.2 m depth the DepthNet does not leave it in 250 steps;
        the motion then learns nothing (EPE ratio 1.00-1.03, cosine <= 0.16, IoU 0.14 after phase 3).
    rung 3 (nothing given): depth AbsRel 0.358 after phase 1 (constant 0.584; object pixels 0.544);
        end of phase 2: paper 1.00 0.06 0.00, R 0.93 0.20 0.07 (Otsu foreground 0.34, box alone 0.62);
        phase 3 with R's g 30 raised the object AbsRel to 0.82-0.85 and the EPE ratio to 1.12. In the demo
        (`dacsac-lite demo --set ...`, its 6 streets) R in phase 2 and mp 0.17 in phase 3 ended at an EPE ratio
        of 1.97, R in phase 2 alone at 1.49 (IoU 0.075, Otsu 0.32): phase 3 grows the field the wrong way, so
        `configs/synthetic.yaml` keeps the paper's weights. The demo's own schedule (100 + 50 steps of phases 2 and 3): paper
        1.00 -> 0.97, R 1.00 -> 1.27.

The full pipeline does not learn the field in these budgets: the lite DepthNet at 208 x 64 blurs the cars into
the road (object AbsRel 0.54), and L_g, the term that carries rung 1, then measures the depth network's errors
more than the cars' motion.

What made the difference: lambda_mp by the paper's own rule (section 4.1: each weighted loss about 0.05 x
lambda_p L_p; `--profile` gives L_mp = 0.031 and L_p = 0.18 at the truth, so 0.17 to 0.29 instead of the
supplement's 0.5 / 1.0 tuned at 832 x 256), then lambda_g (the only term that sees motion along the viewing
ray, most of a car's motion here: 3 -> 10 -> 30), then `residual_in_boxes`. L_mr in phase 3 raises the IoU
(0.10 -> 0.18 over 200 steps from the same phase-2 weights) at an equal EPE. Not kept: blur, a larger
learning rate, a larger output scale. The IoU stays below the box alone even for the supervised field:
Eq. 3 accepts a vector only within 20 % per axis of the hypothesis.
"""

from __future__ import annotations

import argparse
import json
import time
from pathlib import Path

import numpy as np
import torch

from dacsac_lite.csac import box_pixels, contrastive_penalty, magnitude, motion_segmentation
from dacsac_lite.data.synthetic import write_splits
from dacsac_lite.eval.motionseg import MIN_MOTION, box_union, mask_iou, matched_moving_objects
from dacsac_lite.objective import objective, objective_profile
from dacsac_lite.pipeline import gt_residual_overrides, oracle_overrides
from dacsac_lite.train.checkpoint import save_checkpoint
from dacsac_lite.train.config import load_config
from dacsac_lite.train.phases import apply_phase, get_phase
from dacsac_lite.train.trainer import Trainer, phase_of
from dacsac_lite.train.validation import csac_at, depth_scale, segmentation_pair, to_device, validate

CONFIG = Path(__file__).resolve().parents[1] / "configs" / "synthetic.yaml"
RESULTS = Path(__file__).resolve().parent / "results" / "ladder"
TRAIN_SEED, VAL_SEED = 1, 7  # the demo's training streets (its `write_dataset(..., seed + 1)`), unseen ones
TEST_STREETS, TEST_SNIPPETS = 12, 96  # `--test`: held-out streets of a seed no setting was chosen on, snippets scored
ORACLE = {1: ["depth", "pose"], 2: ["pose"], 3: []}
SIZE_BINS = ((0, 50), (50, 150), (150, 400), (400, None))  # `diagnose`'s car sizes, pixels at 208 x 64
# the motion recipe of the table below (each a departure, a named option; configs/synthetic.yaml keeps the paper's)
RECIPE = ["loss.weights.phase2.mp=0.17", "loss.weights.phase2.g=30", "loss.csac_relative_floor=0.3",
          "model.residual_in_boxes=true"]


def write_ladder_data(root: Path, train: int = 6, val: int = 4, frames: int = 20, size=(64, 208)) -> Path:
    """Training streets of the demo (seed 1) and validation streets of another seed, one prepared root."""
    return write_splits(root, {"train": (train, frames, TRAIN_SEED), "val": (val, frames, VAL_SEED)}, *size)


def write_test_data(root: Path, seed: int, streets: int = TEST_STREETS, frames: int = 20, size=(64, 208)) -> Path:
    """`streets` streets of `seed` as the validation split of their own root (the train split lists them too)."""
    return write_splits(root, {"train": (streets, frames, seed), "val": (streets, frames, seed)}, *size)


def test(rung: int, checkpoint: Path, root: Path, out: Path, overrides: list[str]) -> dict:
    """The validation metrics of trained weights on held-out streets (`write_test_data`), `TEST_SNIPPETS` snippets."""
    cfg = rung_config(rung, root, out / "test", {3: 1}, 1, [*overrides, f"train.val_snippets={TEST_SNIPPETS}"])
    trainer = Trainer(cfg, init=checkpoint)
    return validate(trainer.model, trainer.validation_batches(), oracle=cfg.train.oracle, options=cfg.loss)


def rung_config(rung: int, root: Path, out: Path, motion: dict[int, int], every: int, overrides: list[str]):
    """The Trainer config of rung 1-3: the demo's, with the oracle, the motion phases' lengths, validation cadence.

    motion: {phase: steps} of the motion phases (2 and/or 3); rung 2 adds phase 1 (250 steps, the CPU preset's),
    rung 3 phases 1 and 2 as the demo has them unless `motion` names phase 2.
    """
    steps = {**({1: 250} if rung in (2, 3) else {}), **({2: 100} if rung == 3 else {}), **motion}
    epochs = [max(steps.get(p, 0) // every, 0) for p in (1, 2, 3)]
    phases = sorted(p for p, n in steps.items() if n > 0)
    return load_config(CONFIG, [
        f"data.root={root}", f"train.out_dir={out}", f"train.oracle={json.dumps(ORACLE[rung])}",
        f"train.phases={phases}", f"train.epochs={epochs}", f"train.samples_per_epoch={4 * every}",
        "train.progress=false", "train.val_snippets=24", *overrides,
    ])


def supervised(cfg, steps: int, every: int) -> list[dict]:
    """Rung 0: the residual branch fitted to the true field, true depth and pose as inputs; validation records."""
    trainer = Trainer(cfg)
    model = trainer.model
    params = apply_phase(get_phase(3), model)
    optimizer = torch.optim.Adam(params, lr=cfg.train.lr)
    records, step, start = [], 0, time.perf_counter()
    while step <= steps:
        for batch in trainer._epoch_batches(3):
            if step % every == 0:
                metrics = validate(model, trainer.validation_batches(), oracle=cfg.train.oracle, options=cfg.loss)
                records.append({"global_step": step, "time": round(time.perf_counter() - start, 1), **metrics})
            if step == steps:
                save_checkpoint(Path(cfg.train.out_dir) / "last.pt", cfg, model)
                return records
            batch = to_device(batch, trainer.device)
            truth = gt_residual_overrides(batch["gt_residual"])
            out = model(batch, overrides=oracle_overrides(batch, cfg.train.oracle), pairs=list(truth))
            loss = sum((p.residual - truth[(p.source, p.target)]).square().sum(1).mean() for p in out.pairs)
            optimizer.zero_grad(set_to_none=True)
            loss.backward()
            optimizer.step()
            step += 1
        trainer.progress["epoch"] += 1
    return records


def run(
    rung: int, name: str, motion: dict[int, int], every: int, overrides: list[str], root: Path, out: Path,
    init: Path | None = None,
) -> dict:
    """Train rung `rung` (from the weights in `init`, if given) and return its validation records and speed."""
    run_dir = out / name
    cfg = rung_config(rung if rung else 1, root, run_dir, motion, every, overrides)
    steps = sum(motion.values())
    start = time.perf_counter()
    if rung == 0:
        records = supervised(cfg, steps, every)
    else:
        Trainer(cfg, init=init).fit()
        log = [json.loads(line) for line in (run_dir / "log.jsonl").read_text().splitlines()]
        records = [r for r in log if r["kind"] == "val"]
    wall = time.perf_counter() - start
    return {"rung": rung, "name": name, "overrides": overrides, "motion_steps": motion, "wall_s": round(wall, 1),
            "s_per_step": round(wall / max(steps, 1), 3), "records": records}


def descent_cosine(trainer: Trainer, weights: dict, options, a: float = 0.0) -> tuple[float, float]:
    """How well the objective's descent direction at `a` x the true field points to the truth on moving cars.

    Returns (mean over moving pixels of the cosine between -gradient and the true vector, mean over moving
    cars of the cosine between -gradient summed over the car and its mean true motion: the direction a
    rigid motion of the car would take).
    """
    pixel, n_pixel, car, n_car = 0.0, 0, 0.0, 0
    for batch in trainer.validation_batches():
        truth = gt_residual_overrides(batch["gt_residual"])
        field = {k: (a * v).requires_grad_() for k, v in truth.items()}
        out = trainer.model(batch, overrides={**oracle_overrides(batch, ["depth", "pose"]), "residual": field},
                            pairs=list(truth))
        loss, _ = objective(out, batch, weights, options)
        grads = torch.autograd.grad(loss, list(field.values()))
        for (s_, t), g in zip(truth, grads):
            moving, ids = batch["gt_moving"][:, t, 0], batch["gt_instance"][:, t, 0]
            cos = torch.nn.functional.cosine_similarity(-g, truth[(s_, t)], dim=1, eps=1e-12)[moving]
            pixel, n_pixel = pixel + float(cos.sum()), n_pixel + int(cos.numel())
            for b in range(len(ids)):
                for k in torch.unique(ids[b][moving[b]]):
                    m = ids[b] == k
                    down, true = -g[b][:, m].sum(1), truth[(s_, t)][b][:, m].mean(1)
                    car += float(torch.nn.functional.cosine_similarity(down, true, dim=0, eps=1e-12))
                    n_car += 1
    return pixel / max(n_pixel, 1), car / max(n_car, 1)


def profile(root: Path, out: Path, overrides: list[str], phase: int = 3) -> dict:
    """`objective.objective_profile` of phase `phase`'s weights, averaged over the validation snippets."""
    cfg = rung_config(1, root, out / "profile", {phase: 1}, 1, overrides)
    trainer = Trainer(cfg)
    weights = phase_of(cfg, phase).weights
    batches = list(trainer.validation_batches())
    table: dict[float, dict[str, float]] = {}
    for batch in batches:
        for a, terms in objective_profile(trainer.model, batch, weights, cfg.loss).items():
            row = table.setdefault(a, {})
            for k, v in terms.items():
                row[k] = row.get(k, 0.0) + v / len(batches)
    for a, row in table.items():
        row["total"] = sum(v for k, v in row.items() if k not in ("s", "h"))
        row["cos_pixel"], row["cos_car"] = descent_cosine(trainer, {k: w for k, w in weights.items() if k != "mc"}, cfg.loss, a)
    return table


def box_filled(truth: torch.Tensor, instance: torch.Tensor, moving: torch.Tensor) -> torch.Tensor:
    """The true field [B,3,H,W] with each moving car's mean vector also on the road and background of its tight box."""
    field = truth.clone()
    for b in range(truth.shape[0]):
        for k in torch.unique(instance[b][moving[b]]).tolist():
            car = instance[b] == k
            ys, xs = car.nonzero(as_tuple=True)
            box = torch.zeros_like(car)
            box[ys.min():ys.max() + 1, xs.min():xs.max() + 1] = True
            field[b][:, box & (instance[b] == 0)] = truth[b][:, car].mean(1, keepdim=True)
    return field


def spread(root: Path, out: Path, overrides: list[str]) -> dict[str, dict[str, float]]:
    """L_p and L_g (true depth and pose) of no motion, the true field and `box_filled`, over the validation snippets."""
    cfg = rung_config(1, root, out / "spread", {2: 1}, 1, overrides)
    trainer = Trainer(cfg)
    batches = list(trainer.validation_batches())
    table: dict[str, dict[str, float]] = {}
    with torch.no_grad():
        for batch in batches:
            truth = gt_residual_overrides(batch["gt_residual"])
            fields = {"zero": {k: 0 * v for k, v in truth.items()}, "truth": truth,
                      "box-filled": {(a, b): box_filled(v, batch["gt_instance"][:, b, 0], batch["gt_moving"][:, b, 0])
                                     for (a, b), v in truth.items()}}
            for name, residual in fields.items():
                outputs = trainer.model(batch, overrides={**oracle_overrides(batch, ["depth", "pose"]), "residual": residual},
                                        pairs=list(truth))
                for k, v in objective(outputs, batch, {"p": 1.0, "g": 1.0}, cfg.loss)[1].items():
                    table.setdefault(name, {})[k] = table.get(name, {}).get(k, 0.0) + float(v) / len(batches)
    return table


def car_agreement(residual: torch.Tensor, truth: torch.Tensor, car: torch.Tensor) -> tuple[float, float, torch.Tensor]:
    """A car's mean predicted vector against its mean true one g (over its pixels): fields [3,H,W], car bool [H,W]
    -> (their cosine, length ratio predicted / true, g [3])."""
    p, g = residual[:, car].mean(1), truth[:, car].mean(1)
    return float(torch.nn.functional.cosine_similarity(p, g, dim=0)), float(p.norm() / g.norm().clamp_min(1e-6)), g


def inliers_not_car(inliers: torch.Tensor, car: torch.Tensor, margin: float = 0.1) -> float:
    """Share of the inliers [H,W] inside the car's [H,W] tight box (grown by `margin` a side) that are not the car."""
    ys, xs = car.nonzero(as_tuple=True)
    dy, dx = int(margin * (ys.max() - ys.min() + 1)), int(margin * (xs.max() - xs.min() + 1))
    window = (slice(max(int(ys.min()) - dy, 0), int(ys.max()) + dy + 1), slice(max(int(xs.min()) - dx, 0), int(xs.max()) + dx + 1))
    hits = inliers[window]
    return float((hits & ~car[window]).sum() / hits.sum().clamp_min(1))


def diagnose(cfg, checkpoint: Path) -> dict:
    """Where a trained field loses the moving-object IoU, on the validation snippets (pair (t+1, t)).

    Per moving car (with a box): the cosine and magnitude ratio of its mean predicted vector against its mean
    true vector, and the share of its pixels that are CSAC inliers (score > 0.5 under its box's best fg
    hypothesis), the share of the inliers around the car (its tight box grown 10 % a side) that are not the car,
    and the share of moving cars with almost none (< 5 %: their box's consensus went to another
    vector, e.g. the road's). Per box pixel: the share of the Otsu foreground that is not a car (road under the car, which
    L_mr's fg term pushes up), and the share of fg / bg pixels where Eq. 5's gradient is alive
    (alpha p (1 - p) > 0.3 of d penalty / d gap; the sigmoid is flat elsewhere) and where it is saturated (gap > 0.5).
    A pixel in two boxes takes the union Otsu mask (`CSACResult.fg_mask`): an approximation where boxes overlap.
    By car size (`SIZE_BINS`, the car's pixels) and by direction (approaching the camera, true t_z < 0, or
    receding): how many moving cars with a box, their mean moving IoU (`validate`'s), that of CSAC on the true
    field, and the median cosine of each car's mean vector with its mean true vector.
    """
    trainer = Trainer(cfg, init=checkpoint)
    model, o = trainer.model.eval(), cfg.loss
    cars: dict[str, list[float]] = {"cosine": [], "magnitude_ratio": [], "inlier_share": [], "inliers_not_car": []}
    px_stats: dict[str, list[torch.Tensor]] = {k: [] for k in ("fg_not_car", "fg_alive", "fg_saturated", "bg_alive", "bg_saturated")}
    sizes, true_z = [], []  # per moving car with a box: its pixels, its mean true motion along the optical axis
    per_car = {"iou": [], "true_iou": [], "cosine": [], "length": []}  # ... its IoU, the truth's, `car_agreement`
    with torch.no_grad():
        for batch in trainer.validation_batches():
            batch = to_device(batch, trainer.device)
            out = model(batch, overrides=oracle_overrides(batch, cfg.train.oracle))
            source, t = segmentation_pair(out.images.shape[1])
            scale = depth_scale(out, batch).view(-1, 1, 1, 1)
            residual, depth = out.pair(source, t).residual * scale, out.depths[:, t] * scale
            boxes = [b[t] for b in batch["boxes"]]
            result = csac_at(residual, depth, boxes, o)
            truth, instance, moving = batch["gt_residual"][:, t], batch["gt_instance"][:, t, 0], batch["gt_moving"][:, t, 0]
            segs = {"iou": motion_segmentation(result, min_motion=MIN_MOTION, boxes=boxes),
                    "true_iou": motion_segmentation(csac_at(truth, depth, boxes, o), min_motion=MIN_MOTION, boxes=boxes)}
            for b in range(len(boxes)):
                inst, box_np = instance[b].cpu().numpy(), boxes[b].cpu().numpy()
                for k, box in matched_moving_objects(inst, moving[b].cpu().numpy(), box_np):
                    car, inside = inst == k, box_union(box, *inst.shape)
                    sizes.append(int(car.sum()))
                    for key, seg in segs.items():
                        per_car[key].append(mask_iou(seg[b, 0].cpu().numpy() & inside, car))
                    cosine, length, g = car_agreement(residual[b], truth[b], torch.from_numpy(car))
                    per_car["cosine"].append(cosine)
                    per_car["length"].append(length)
                    true_z.append(float(g[2]))
            for b in range(len(boxes)):
                for k in torch.unique(instance[b][moving[b]]).tolist():
                    car = instance[b] == k
                    cosine, length, _ = car_agreement(residual[b], truth[b], car)
                    cars["cosine"].append(cosine)
                    cars["magnitude_ratio"].append(length)
                    cars["inlier_share"].append(float((result.inlier_map[b, 0][car] > 0.5).float().mean()))
                    cars["inliers_not_car"].append(inliers_not_car(result.inlier_map[b, 0] > 0.5, car))
            B, _, H, W = residual.shape
            px = box_pixels(boxes, H, W, residual.device)
            v = residual.permute(0, 2, 3, 1).reshape(-1, 3)[px.pixel]
            m = magnitude(v)
            fg = result.fg_mask.reshape(-1)[px.pixel]
            px_stats["fg_not_car"].append((instance.reshape(-1)[px.pixel] == 0)[fg].float())
            for name, sel, m_bar, sign in (("fg", fg, result.fg_motion, 1.0), ("bg", ~fg, result.bg_motion, -1.0)):
                bar = magnitude(m_bar)[px.box][sel]
                gap = (sign * (bar - m[sel]) / bar.clamp_min(o.csac_eps)).clamp_min(0)
                s = contrastive_penalty(v[sel], bar, sign > 0, o.csac_alpha, o.csac_beta, o.csac_eps)  # Eq. 5
                px_stats[f"{name}_alive"].append((o.csac_alpha * s * (1 - s) > 0.3).float())
                px_stats[f"{name}_saturated"].append((gap > 0.5).float())
    summary = {f"car_{k}_median": round(float(torch.tensor(v).median()), 3) for k, v in cars.items()}
    summary.update({k: round(float(torch.cat(v).mean()), 3) for k, v in px_stats.items()})
    summary["car_without_inliers"] = round(float((torch.tensor(cars["inlier_share"]) < 0.05).float().mean()), 3)
    summary["moving_cars"] = len(cars["cosine"])
    sizes, true_z, per_car = np.array(sizes), np.array(true_z), {k: np.array(v) for k, v in per_car.items()}
    groups = {f"cars_{lo}-{hi}px" if hi else f"cars_{lo}+px": (sizes >= lo) & (sizes < (hi or np.inf)) for lo, hi in SIZE_BINS}
    groups.update({"cars_approaching": true_z < 0, "cars_receding": true_z >= 0})
    for name, sel in groups.items():
        summary[name] = {"cars": int(sel.sum()), **({"iou": round(float(per_car["iou"][sel].mean()), 3),
                                                    "true_iou": round(float(per_car["true_iou"][sel].mean()), 3),
                                                    "cosine_median": round(float(np.median(per_car["cosine"][sel])), 3),
                                                    "length_ratio_median": round(float(np.median(per_car["length"][sel])), 3)}
                                                 if sel.any() else {})}
    return summary


def targets(rung: int, record: dict) -> dict[str, bool]:
    """The issue's must-show at one validation record: rung 1 EPE ratio <= 0.5, cosine >= 0.8, moving IoU >= 0.6;
    rung 3 EPE ratio <= 0.8 and IoU above the Otsu foreground's ({} for the other rungs)."""
    f = lambda k: record.get(k, float("nan"))  # noqa: E731
    if rung == 1:
        return {"epe_ratio <= 0.5": f("motion_epe_ratio") <= 0.5, "cosine >= 0.8": f("motion_cosine") >= 0.8,
                "iou >= 0.6": f("motion_iou") >= 0.6}
    if rung == 3:
        return {"epe_ratio <= 0.8": f("motion_epe_ratio") <= 0.8, "iou > otsu": f("motion_iou") > f("motion_iou_otsu")}
    return {}


def print_table(result: dict) -> None:
    """One line per validation: step, EPE ratio, cosine, static ratio, moving IoU and its baselines, L_p moving / static."""
    print(f"rung {result['rung']} {result['name']}: {' '.join(result['overrides']) or '(configs/synthetic.yaml)'}")
    print("  step  epe_ratio  cosine  static  iou    box    otsu   true   Lp_mov Lp_stat abs_rel")
    for r in result["records"]:
        f = lambda k: r.get(k, float("nan"))  # noqa: E731
        print(f"  {r['global_step']:>4}  {f('motion_epe_ratio'):9.3f}  {f('motion_cosine'):6.3f}  "
              f"{f('motion_static_ratio'):6.3f}  {f('motion_iou'):.3f}  "
              f"{f('motion_iou_box'):.3f}  {f('motion_iou_otsu'):.3f}  {f('motion_iou_true'):.3f}  "
              f"{f('photometric_moving'):.3f}  {f('photometric_static'):.3f}   {f('abs_rel'):.3f}")


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--rung", type=int, choices=[0, 1, 2, 3], default=1)
    parser.add_argument("--name", default=None, help="result name (default rung<N>)")
    parser.add_argument("--steps", type=int, default=600, help="steps of phase 3")
    parser.add_argument("--phase2-steps", type=int, default=0, help="steps of phase 2 before phase 3")
    parser.add_argument("--every", type=int, default=50, help="steps between validations")
    parser.add_argument("--set", action="append", default=[], metavar="KEY=VALUE", help="config override (repeatable)")
    parser.add_argument("--recipe", action="store_true", help="add the motion recipe (RECIPE) to the config")
    parser.add_argument("--init", type=Path, default=None, help="start from this checkpoint's weights (e.g. a phase-2 run)")
    parser.add_argument("--data", type=Path, default=Path("out/ladder_data"))
    parser.add_argument("--streets", type=int, default=24, help="training streets")
    parser.add_argument("--out", type=Path, default=Path("runs/ladder"))
    parser.add_argument("--quick", action="store_true", help="smoke run: rung 1, 4 steps, tiny data")
    parser.add_argument("--profile", action="store_true", help="no training: the objective from no motion to the truth")
    parser.add_argument("--profile-phase", type=int, choices=[2, 3], default=3, help="whose weights --profile uses")
    parser.add_argument("--spread", action="store_true",
                        help="no training: L_p and L_g of no motion, the truth, and the truth spread over each car's box")
    parser.add_argument("--test", type=Path, nargs="+", default=None, metavar="CKPT",
                        help="no training: these rung-N checkpoints on held-out streets (--test-seed) and the targets")
    parser.add_argument("--test-seed", type=int, default=12, help="seed of --test's streets (never used to choose a setting)")
    parser.add_argument("--diagnose", type=Path, default=None, metavar="CKPT",
                        help="no training: where this rung-N checkpoint loses the moving IoU (see `diagnose`)")
    args = parser.parse_args()
    torch.set_num_threads(1)
    if args.quick:
        args.steps, args.every, args.data, args.name = 4, 2, args.out / "quick_data", args.name or "quick"
        write_ladder_data(args.data, train=1, val=1, frames=4)
    else:
        write_ladder_data(args.data, train=args.streets)
    name = args.name or f"rung{args.rung}"
    if args.recipe:
        args.set = RECIPE + args.set
    if args.profile:
        table = profile(args.data, args.out, args.set, args.profile_phase)
        keys = list(next(iter(table.values())))
        print(f"objective of phase {args.profile_phase} along a * true field ({' '.join(args.set) or 'configs/synthetic.yaml'}); total without s, h")
        print("    a  " + "  ".join(f"{k:>7}" for k in keys))
        for a, row in table.items():
            print(f"  {a:4.2f} " + "  ".join(f"{row[k]:7.4f}" for k in keys))
        return
    if args.spread:
        for name, row in spread(args.data, args.out, args.set).items():
            print(f"{name:>10}  " + "  ".join(f"L_{k} {v:.5f}" for k, v in row.items()))
        return
    if args.test:
        root = write_test_data(args.data.parent / f"ladder_test{args.test_seed}", args.test_seed)
        rows = {}
        for checkpoint in args.test:
            record = rows[str(checkpoint)] = test(args.rung, checkpoint, root, args.out, args.set)
            verdict = ", ".join(f"{k} {'holds' if ok else 'FAILS'}" for k, ok in targets(args.rung, record).items())
            print(f"{checkpoint}: EPE ratio {record['motion_epe_ratio']:.3f}, cosine {record['motion_cosine']:.3f}, "
                  f"IoU {record['motion_iou']:.3f} (Otsu {record['motion_iou_otsu']:.3f}, box {record['motion_iou_box']:.3f}),"
                  f" depth AbsRel {record.get('abs_rel', float('nan')):.3f}; {verdict}", flush=True)
        RESULTS.mkdir(parents=True, exist_ok=True)
        path = RESULTS / f"{args.name or f'test_rung{args.rung}'}_seed{args.test_seed}.json"
        path.write_text(json.dumps({"rung": args.rung, "test_seed": args.test_seed, "overrides": args.set, "rows": rows}, indent=1))
        print(f"wrote {path}")
        return
    if args.diagnose:
        cfg = rung_config(args.rung or 1, args.data, args.out / "diagnose", {3: 1}, 1, args.set)
        print(json.dumps(diagnose(cfg, args.diagnose), indent=1))
        return
    motion = {p: n for p, n in ((2, args.phase2_steps), (3, args.steps)) if n > 0}
    result = run(args.rung, name, motion, args.every, args.set, args.data, args.out, args.init)
    result["targets"] = targets(args.rung, result["records"][-1]) if result["records"] else {}
    print_table(result)
    if result["targets"]:
        print("targets at the last validation: " + ", ".join(f"{k} {'holds' if ok else 'FAILS'}"
                                                          for k, ok in result["targets"].items()))
    RESULTS.mkdir(parents=True, exist_ok=True)
    (RESULTS / f"{name}.json").write_text(json.dumps(result, indent=1))
    print(f"wrote {RESULTS / f'{name}.json'} ({result['wall_s']:.0f} s, {result['s_per_step']:.2f} s/step)")


if __name__ == "__main__":
    main()
