"""Two-process DistributedDataParallel training (gloo, CPU) started by torchrun ends with the same weights on both ranks.

Run by pytest, this file starts `torchrun --nproc_per_node=2` on itself; run as a script (by torchrun) it is
the worker: a couple of tiny phase-1 and phase-3 steps (one snippet per rank, global batch 2), then each rank
saves its parameters. Batch-norm statistics are not compared: each rank updates them with its own
half of the batch (rank 0's are the ones checkpointed).
"""

import subprocess
import sys
from pathlib import Path

import pytest
import torch
import torch.distributed as dist

ENVIRONMENT_ERRORS = ("Address already in use", "Connection refused", "RendezvousConnectionError", "Errno 97", "Errno 99")


def worker(root: str, out: str) -> None:
    from dacsac_lite.train.config import load_config
    from dacsac_lite.train.trainer import Trainer

    cfg = load_config(None, [
        f"data.root={root}", "data.height=40", "data.width=64", "data.snippet_length=2", "data.val_split=none",
        "model.preset=lite", "train.batch_size=2", "train.samples_per_epoch=4", "train.phases=[1, 3]",
        "train.epochs=[1, 0, 1]", "train.progress=false", "train.device=cpu", f"train.out_dir={out}",
    ])
    tr = Trainer(cfg)
    initial = {k: v.detach().clone() for k, v in tr.model.named_parameters()}
    tr.fit()
    params = {k: v.detach().clone() for k, v in tr.model.named_parameters()}
    torch.save({"initial": initial, "final": params, "world_size": tr.dist.world_size, "steps": tr.progress["global_step"]},
               Path(out) / f"rank{tr.dist.rank}.pt")
    dist.destroy_process_group()


@pytest.fixture(scope="module")
def data_root(tmp_path_factory):
    from dacsac_lite.data.synthetic import write_dataset

    root = tmp_path_factory.mktemp("synthetic")
    write_dataset(root, num_sequences=2, num_frames=4, height=40, width=64, seed=0, progress=False)
    return root


def test_two_ranks_end_with_identical_weights(data_root, tmp_path):
    if not (dist.is_available() and dist.is_gloo_available()):
        pytest.skip("torch.distributed with gloo is not available")
    cmd = [sys.executable, "-m", "torch.distributed.run", "--standalone", "--nproc_per_node=2", __file__,
           str(data_root), str(tmp_path)]
    run = subprocess.run(cmd, capture_output=True, text=True, timeout=600)
    if run.returncode != 0 and any(e in run.stderr for e in ENVIRONMENT_ERRORS):
        pytest.skip(f"cannot start 2 processes here: {run.stderr[-300:]}")
    assert run.returncode == 0, run.stderr[-3000:]
    r0, r1 = (torch.load(tmp_path / f"rank{r}.pt", weights_only=True) for r in (0, 1))
    assert r0["world_size"] == r1["world_size"] == 2 and r0["steps"] == r1["steps"] == 4
    assert r0["final"].keys() == r1["final"].keys()
    for k in r0["final"]:
        assert torch.equal(r0["final"][k], r1["final"][k]), f"ranks differ in {k}"
    moved = [k for k in r0["final"] if not torch.equal(r0["final"][k], r0["initial"][k])]
    assert any(k.startswith("depth_net.") for k in moved) and any(k.startswith("motion_net.residual_decoder.") for k in moved)
    assert (tmp_path / "last.pt").is_file()


if __name__ == "__main__":
    worker(sys.argv[1], sys.argv[2])
