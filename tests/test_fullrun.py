"""dacsac_lite.fullrun: the odometry of the full runs is the model's own ego-motion."""

import numpy as np
import torch

from dacsac_lite import fullrun
from dacsac_lite.data import format as fmt
from dacsac_lite.data.synthetic import write_dataset
from dacsac_lite.eval.odometry import relative_poses
from dacsac_lite.pipeline import DacsacModel


def test_predict_trajectory_chains_the_models_ego_motion(tmp_path):
    """Chapter 09's trajectory: consecutive steps equal `DacsacModel.ego_motion`, not the decoder's one call."""
    (name,) = write_dataset(tmp_path, 1, 4, 64, 208, seed=3, progress=False)
    seq = tmp_path / name
    torch.manual_seed(0)
    model = DacsacModel(preset="lite")
    steps = relative_poses(fullrun.predict_trajectory(model, seq, batch_size=2))
    assert model.training  # predict_trajectory gives the model its mode back
    images = torch.stack([fullrun.image_tensor(fmt.read_image(seq / f"{fmt.frame_name(i)}.png"))
                          for i in fmt.list_frames(seq)])
    model.eval()
    with torch.no_grad():
        depths = model.depth_net(images)
        want = model.ego_motion(images[:-1], depths[:-1], images[1:], depths[1:]).double().numpy()
        decoder = model.motion_net.ego(images[:-1], depths[:-1], images[1:], depths[1:]).double().numpy()
    assert steps.shape == (3, 4, 4)
    assert np.allclose(steps, want, atol=1e-5)
    assert not np.allclose(steps, decoder, atol=1e-5)  # the decoder alone is not the model's motion
