"""Random image augmentations, batched on (N, 3, H, W) float tensors in [0, 1]: a random resized crop (bilinear
resample), a horizontal flip, colour distortion (brightness, contrast, saturation) and grayscale.

A draw (``draw_augmentation``) is a dict of parameter tensors, so one draw applies to many images
(``apply_augmentation``): SimCLR's two views of each image (``nistbench.estimation.simclr``) and the fixed
augmented views of a dataset's image embeddings (``nistbench.estimation.image_embedding``).
"""

from __future__ import annotations

import math

from nistbench.estimation.backbone import _torch


def draw_augmentation(n: int, generator, *, strength: float = 1.0, crop_scale: tuple[float, float] = (0.3, 1.0)):
    """Random parameters of n augmentations (a dict of tensors), so a draw can be applied to many images."""
    torch = _torch()

    def u(lo, hi, size=(n,)):
        return lo + (hi - lo) * torch.rand(size, generator=generator)

    scale = u(*crop_scale)
    log_ratio = u(math.log(3 / 4), math.log(4 / 3))
    ratio = torch.exp(log_ratio)
    w = torch.sqrt(scale * ratio).clamp(max=1.0)
    h = torch.sqrt(scale / ratio).clamp(max=1.0)
    s = 0.4 * strength
    jitter = torch.rand(n, generator=generator) < 0.8
    return {
        "w": w, "h": h, "cx": u(-1, 1) * (1 - w), "cy": u(-1, 1) * (1 - h),
        "flip": torch.rand(n, generator=generator) < 0.5,
        "brightness": torch.where(jitter, u(1 - s, 1 + s), torch.ones(n)),
        "contrast": torch.where(jitter, u(1 - s, 1 + s), torch.ones(n)),
        "saturation": torch.where(jitter, u(1 - s, 1 + s), torch.ones(n)),
        "gray": torch.rand(n, generator=generator) < 0.2 * strength,
    }


def apply_augmentation(x, params, out_px: int):
    """Crop (bilinear resample to out_px), flip and colour-distort a batch; ``params`` of len N or 1 (one
    augmentation for every image)."""
    torch = _torch()
    F = torch.nn.functional
    n = x.shape[0]
    p = {k: (v.expand(n) if v.shape[0] == 1 else v) for k, v in params.items()}
    sx = torch.where(p["flip"], -p["w"], p["w"])
    theta = torch.zeros(n, 2, 3)
    theta[:, 0, 0], theta[:, 0, 2] = sx, p["cx"]
    theta[:, 1, 1], theta[:, 1, 2] = p["h"], p["cy"]
    grid = F.affine_grid(theta, (n, 3, out_px, out_px), align_corners=False)
    y = F.grid_sample(x, grid, mode="bilinear", padding_mode="border", align_corners=False)
    y = y * p["brightness"].view(n, 1, 1, 1)
    mean = y.mean(dim=(1, 2, 3), keepdim=True)
    y = (y - mean) * p["contrast"].view(n, 1, 1, 1) + mean
    gray = (0.299 * y[:, 0:1] + 0.587 * y[:, 1:2] + 0.114 * y[:, 2:3])
    y = (y - gray) * p["saturation"].view(n, 1, 1, 1) + gray
    y = torch.where(p["gray"].view(n, 1, 1, 1), gray.expand_as(y), y)
    return y.clamp(0.0, 1.0)
