"""Evaluation of depth, scene flow, motion segmentation and visual odometry (the paper's §4.3-4.5, Tables 2, 4-8).

- `depth`: Monodepth2's seven metrics and the KITTI Eigen / Cityscapes / Waymo protocols, with the `obj` variant.
- `sceneflow`: the devkit's D1 / D2 / Fl / SF outlier rates (bg / fg / all); its PNG formats are `data.sceneflow_maps`.
- `motionseg`: IoU / mean IoU of object masks with the box prior.
- `odometry`: snippet ATE (SfMLearner) and the devkit's t_err / r_err.
- `cli`: `dacsac-lite eval depth|sceneflow|motionseg|vo` over prediction files.
"""

from dacsac_lite.eval import depth, motionseg, odometry, sceneflow

__all__ = ["depth", "motionseg", "odometry", "sceneflow"]
