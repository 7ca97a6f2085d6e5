"""WasteDet: a tiny anchor-free detector for the four waste classes, sized for a 2-core CPU.

Layout (input 3 x H x W, H and W multiples of 32):

- backbone: plain 3x3 stride-2 convolutions down to stride 32, with a CSP-lite residual block
  (half the channels go through two 3x3 convolutions, then a 1x1 merge) at strides 8, 16, 32;
- neck: FPN top-down path (1x1 laterals, nearest upsampling, addition, one depthwise-separable
  3x3 per level);
- head: per level, decoupled depthwise-separable class and box branches; the class branch gives
  ``C`` logits, the box branch four distances (left, top, right, bottom) from the cell centre to
  the box sides, in units of the level's stride (softplus keeps them positive).

Regular convolutions with BatchNorm + ReLU are used where they are cheap, depthwise ones where
channels are wide, because that is what runs fastest in onnxruntime on a small CPU.
``ExportWrapper`` turns the raw outputs into the Ultralytics YOLOv8 layout ``[B, 4 + C, N]``
(cx, cy, w, h in input pixels, then sigmoid class scores) inside the graph.
"""

from __future__ import annotations

import torch
from torch import nn
from torch.nn import functional as F

STRIDES = (8, 16, 32)


class ConvBN(nn.Sequential):
    """k x k convolution (optionally grouped) + BatchNorm + optional ReLU."""

    def __init__(
        self, c_in: int, c_out: int, k: int = 3, s: int = 1, groups: int = 1, act: bool = True
    ):
        super().__init__(
            nn.Conv2d(c_in, c_out, k, s, k // 2, groups=groups, bias=False),
            nn.BatchNorm2d(c_out),
            nn.ReLU(inplace=True) if act else nn.Identity(),
        )


class DWSep(nn.Sequential):
    """Depthwise 3x3 then pointwise 1x1: a 3x3 receptive field at a fraction of the cost."""

    def __init__(self, c_in: int, c_out: int, s: int = 1):
        super().__init__(ConvBN(c_in, c_in, 3, s, groups=c_in), ConvBN(c_in, c_out, 1))


class CSPBlock(nn.Module):
    """Split the channels; one half passes through a residual pair of 3x3 convs; merge with 1x1."""

    def __init__(self, c: int):
        super().__init__()
        h = c // 2
        self.split = ConvBN(c, 2 * h, 1)
        self.conv1 = ConvBN(h, h, 3)
        self.conv2 = ConvBN(h, h, 3)
        self.merge = ConvBN(3 * h, c, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a, b = self.split(x).chunk(2, dim=1)
        y = b + self.conv2(self.conv1(b))
        return self.merge(torch.cat([a, b, y], dim=1))


class Head(nn.Module):
    """Decoupled class / box prediction for one level."""

    def __init__(self, c: int, num_classes: int, prior: float = 0.01):
        super().__init__()
        self.cls = nn.Sequential(DWSep(c, c), nn.Conv2d(c, num_classes, 1))
        self.box = nn.Sequential(DWSep(c, c), nn.Conv2d(c, 4, 1))
        nn.init.constant_(self.cls[-1].bias, float(-torch.log(torch.tensor((1 - prior) / prior))))
        nn.init.constant_(self.box[-1].bias, 1.0)

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor]:
        return self.cls(x), self.box(x)


class WasteDet(nn.Module):
    """The network. ``forward`` returns raw per-level outputs for training (see ``flatten``).

    Args:
        num_classes: number of classes ``C``.
        widths: channels at strides 2, 4, 8, 16, 32.
        neck: channels of the FPN outputs at strides 8, 16, 32.
    """

    def __init__(
        self,
        num_classes: int = 4,
        widths: tuple[int, int, int, int, int] = (16, 32, 48, 96, 128),
        neck: tuple[int, int, int] = (48, 64, 64),
    ):
        super().__init__()
        w = widths
        self.num_classes = num_classes
        self.strides = STRIDES
        self.stem = nn.Sequential(ConvBN(3, w[0], 3, 2), ConvBN(w[0], w[1], 3, 2))
        self.s8 = nn.Sequential(ConvBN(w[1], w[2], 3, 2), CSPBlock(w[2]))
        self.s16 = nn.Sequential(ConvBN(w[2], w[3], 3, 2), CSPBlock(w[3]))
        self.s32 = nn.Sequential(ConvBN(w[3], w[4], 3, 2), CSPBlock(w[4]))
        self.lat = nn.ModuleList(ConvBN(c, n, 1) for c, n in zip(w[2:], neck, strict=True))
        self.down = nn.ModuleList(ConvBN(neck[i + 1], neck[i], 1) for i in range(2))
        self.smooth = nn.ModuleList(DWSep(n, n) for n in neck)
        self.heads = nn.ModuleList(Head(n, num_classes) for n in neck)

    def forward(self, x: torch.Tensor) -> list[tuple[torch.Tensor, torch.Tensor]]:
        """x: (B, 3, H, W) RGB in [0, 1].

        Returns per level: class logits (B, C, h, w) and raw ltrb distances (B, 4, h, w)."""
        c3 = self.s8(self.stem(x))
        c4 = self.s16(c3)
        c5 = self.s32(c4)
        p5 = self.lat[2](c5)
        p4 = self.lat[1](c4) + F.interpolate(self.down[1](p5), size=c4.shape[-2:], mode="nearest")
        p3 = self.lat[0](c3) + F.interpolate(self.down[0](p4), size=c3.shape[-2:], mode="nearest")
        feats = [self.smooth[0](p3), self.smooth[1](p4), self.smooth[2](p5)]
        return [h(f) for h, f in zip(self.heads, feats, strict=True)]

    @staticmethod
    def decode(raw: torch.Tensor, points: torch.Tensor, stride: torch.Tensor) -> torch.Tensor:
        """Raw box outputs (B, A, 4) -> xyxy pixels (B, A, 4): see :func:`decode_xyxy`."""
        return decode_xyxy(raw, points, stride)


def make_anchors(
    shapes: list[tuple[int, int]], strides=STRIDES, device=None
) -> tuple[torch.Tensor, torch.Tensor]:
    """Cell centres of every level, in input pixels.

    Returns: points (A, 2) float32 (x, y), stride (A,) float32; levels in order, row-major.
    """
    pts, st = [], []
    for (h, w), s in zip(shapes, strides, strict=True):
        ys, xs = torch.meshgrid(
            torch.arange(h, device=device, dtype=torch.float32),
            torch.arange(w, device=device, dtype=torch.float32),
            indexing="ij",
        )
        pts.append(torch.stack([xs, ys], -1).reshape(-1, 2).add_(0.5).mul_(s))
        st.append(torch.full((h * w,), float(s), device=device))
    return torch.cat(pts), torch.cat(st)


def flatten(
    outputs: list[tuple[torch.Tensor, torch.Tensor]],
) -> tuple[torch.Tensor, torch.Tensor, list]:
    """Concatenate levels: cls logits (B, A, C), ltrb raw (B, A, 4), and the level shapes."""
    cls = torch.cat([c.flatten(2) for c, _ in outputs], 2).transpose(1, 2)
    box = torch.cat([b.flatten(2) for _, b in outputs], 2).transpose(1, 2)
    return cls, box, [tuple(c.shape[-2:]) for c, _ in outputs]


def decode_xyxy(raw: torch.Tensor, points: torch.Tensor, stride: torch.Tensor) -> torch.Tensor:
    """Raw ltrb (B, A, 4) -> boxes xyxy (B, A, 4) in input pixels."""
    d = F.softplus(raw) * stride[:, None]
    return torch.cat([points - d[..., :2], points + d[..., 2:]], -1)


class ExportWrapper(nn.Module):
    """Model + in-graph decoding to the YOLOv8 layout: (B, 4 + C, A) = cx, cy, w, h, sigmoid scores.

    Any model with ``strides``, per-level (class logits, raw box) outputs and a ``decode(raw,
    points, stride)`` of its box parameterisation (:class:`WasteDet`, ``yolox.WasteDetX``).

    The anchor grid is fixed for ``imgsz`` (h, w) at export, so it is stored as constants.
    ``score_power`` (gamma) exports ``score ** gamma``: a monotonic recalibration that changes no
    ranking (so no AP and no NMS result) but puts the best operating point at the runtime's
    default threshold of 0.25 (the task-aligned soft targets make raw scores run low).
    """

    def __init__(self, model: nn.Module, imgsz: tuple[int, int], score_power: float = 1.0):
        super().__init__()
        self.model = model
        self.score_power = float(score_power)
        shapes = [(imgsz[0] // s, imgsz[1] // s) for s in model.strides]
        points, stride = make_anchors(shapes, model.strides)
        self.register_buffer("points", points, persistent=False)
        self.register_buffer("stride", stride, persistent=False)

    def forward(self, images: torch.Tensor) -> torch.Tensor:
        cls, raw, _ = flatten(self.model(images))
        xyxy = self.model.decode(raw, self.points, self.stride)
        x1y1, x2y2 = xyxy[..., :2], xyxy[..., 2:]
        cxcywh = torch.cat([(x1y1 + x2y2) * 0.5, x2y2 - x1y1], -1)
        scores = cls.sigmoid()
        if self.score_power != 1.0:
            scores = scores.pow(self.score_power)
        return torch.cat([cxcywh, scores], -1).transpose(1, 2)


def count_macs(model: nn.Module, imgsz: tuple[int, int]) -> int:
    """Multiply-accumulates of one forward pass at ``imgsz`` (h, w), counting convolutions only."""
    macs = 0

    def hook(m: nn.Conv2d, _inp, out):
        nonlocal macs
        macs += out.numel() * (m.in_channels // m.groups) * m.kernel_size[0] * m.kernel_size[1]

    hs = [m.register_forward_hook(hook) for m in model.modules() if isinstance(m, nn.Conv2d)]
    was = model.training
    model.eval()
    with torch.no_grad():
        model(torch.zeros(1, 3, *imgsz))
    model.train(was)
    for h in hs:
        h.remove()
    return macs
