"""SimCLR pretraining of the shipped image backbone (Chen et al. 2020).

The backbone (``nistbench.estimation.backbone.small_resnet``) is trained without labels on wrist-camera images
(the shipped one on simulated runs whose seeds are disjoint from every benchmark dataset's,
``nistbench.sim.pretraining``): two
random views of each image (random resized crop, horizontal flip, colour distortion, random grayscale:
``nistbench.estimation.augment``) go through the backbone and a projection MLP, and the NT-Xent loss pulls the
two views of one image together and pushes the other 2N - 2 images of the batch away. The projection head is dropped afterwards.

``train_backbone`` trains on a dataset's images and writes the weights file.
"""

from __future__ import annotations

import time
from dataclasses import dataclass
from pathlib import Path

import numpy as np

from nistbench.estimation.augment import apply_augmentation, draw_augmentation
from nistbench.estimation.backbone import _torch, save_backbone, small_resnet
from nistbench.progress import track


@dataclass(frozen=True)
class SimCLRConfig:
    input_px: int = 64
    widths: tuple[int, ...] = (16, 32, 64, 128)
    projection_dim: int = 64
    epochs: int = 25
    batch_size: int = 256
    lr: float = 1e-3
    weight_decay: float = 1e-6
    temperature: float = 0.5
    seed: int = 0


def nt_xent(z1, z2, temperature: float):
    """The NT-Xent loss of paired projections (N, d): cross-entropy of each view against its partner among the
    other 2N - 1 views, by cosine similarity / temperature."""
    torch = _torch()
    F = torch.nn.functional
    z = F.normalize(torch.cat([z1, z2]), dim=1)
    sim = z @ z.T / temperature
    n = z1.shape[0]
    sim.fill_diagonal_(float("-inf"))
    target = torch.cat([torch.arange(n, 2 * n), torch.arange(0, n)])
    return F.cross_entropy(sim, target)


# --- pretraining -----------------------------------------------------------------------------------------------

def load_images(dataset, *, px: int, progress: bool = False) -> np.ndarray:
    """Every camera frame of a dataset, resized to (N, px, px, 3) uint8."""
    import cv2

    from nistbench.dataset import Dataset
    from nistbench.recording import read_run

    if not isinstance(dataset, Dataset):
        dataset = Dataset.open(dataset)
    out = []
    for run_id in track(dataset.run_ids, "reading images", enabled=progress):
        run = read_run(dataset.path(run_id), streams=("image",))
        for i in range(len(run.images)):
            out.append(cv2.resize(run.image(i), (px, px), interpolation=cv2.INTER_AREA))
    return np.stack(out)


def pretrain(images: np.ndarray, config: SimCLRConfig = SimCLRConfig(), *, progress: bool = False,
             log=None):
    """Train a small ResNet with SimCLR on (N, px, px, 3) uint8 images; returns (net, mean, std, history)."""
    torch = _torch()
    torch.manual_seed(config.seed)
    gen = torch.Generator().manual_seed(config.seed)
    data = torch.from_numpy(images).permute(0, 3, 1, 2).contiguous()  # uint8, converted per batch
    mean = (data.float() / 255).mean(dim=(0, 2, 3))
    std = (data.float() / 255).std(dim=(0, 2, 3))
    net = small_resnet(config.widths)
    head = torch.nn.Sequential(torch.nn.Linear(net.dim, net.dim), torch.nn.ReLU(),
                               torch.nn.Linear(net.dim, config.projection_dim))
    params = list(net.parameters()) + list(head.parameters())
    opt = torch.optim.Adam(params, lr=config.lr, weight_decay=config.weight_decay)
    steps_per_epoch = len(data) // config.batch_size
    sched = torch.optim.lr_scheduler.CosineAnnealingLR(opt, T_max=max(1, config.epochs * steps_per_epoch))
    norm = lambda x: (x - mean.view(1, 3, 1, 1)) / std.view(1, 3, 1, 1)  # noqa: E731
    history = []
    net.train()
    for epoch in track(range(config.epochs), "SimCLR epochs", enabled=progress):
        t0, losses = time.perf_counter(), []
        order = torch.randperm(len(data), generator=gen)
        for b in range(steps_per_epoch):
            x = data[order[b * config.batch_size:(b + 1) * config.batch_size]].float() / 255
            v1 = apply_augmentation(x, draw_augmentation(len(x), gen), config.input_px)
            v2 = apply_augmentation(x, draw_augmentation(len(x), gen), config.input_px)
            loss = nt_xent(head(net(norm(v1))), head(net(norm(v2))), config.temperature)
            opt.zero_grad()
            loss.backward()
            opt.step()
            sched.step()
            losses.append(loss.item())
        history.append({"epoch": epoch, "loss": float(np.mean(losses)), "seconds": time.perf_counter() - t0})
        if log is not None:
            log(f"epoch {epoch + 1}/{config.epochs}: NT-Xent {history[-1]['loss']:.3f} "
                f"({history[-1]['seconds']:.0f} s)")
    net.eval()
    return net, mean.tolist(), std.tolist(), history


def train_backbone(out: str | Path, *, dataset_dir: str | Path, config: SimCLRConfig = SimCLRConfig(),
                   dataset_info: dict | None = None, progress: bool = False, log=None) -> Path:
    """Train the backbone on every image of the dataset at ``dataset_dir`` and write its weights to ``out``, with
    ``dataset_info`` (what the dataset is) in their provenance."""
    images = load_images(dataset_dir, px=config.input_px, progress=progress)
    net, mean, std, history = pretrain(images, config, progress=progress, log=log)
    info = {"method": "SimCLR", "dataset": dataset_info, "images": int(len(images)),
            "config": {k: list(v) if isinstance(v, tuple) else v for k, v in vars(config).items()},
            "final_loss": history[-1]["loss"] if history else None,
            "train_seconds": round(sum(h["seconds"] for h in history), 1),
            "command": "nistbench backbone pretrain"}
    return save_backbone(out, net, input_px=config.input_px, mean=mean, std=std, widths=config.widths, info=info)
