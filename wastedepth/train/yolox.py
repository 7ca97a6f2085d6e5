"""YOLOX-Nano (Megvii, Apache-2.0) as a trainable PyTorch module, started from the COCO weights
of an ONNX export, with a waste head in the project's YOLOv8 layout.

Why: the bundled detector must see real photos, and 435 labelled real photos are too few to learn
real-image features from scratch on a CPU. The only pretrained weights on hand are two COCO ONNX
exports (``../shared/data/onnx_yolox_nano``, ``onnx_nanodet_m``, both Apache-2.0). YOLOX-Nano's
graph is plain convolutions (BatchNorm folded in) and SiLU, so the architecture is written here as
in the YOLOX paper / code (CSPDarknet-nano backbone, PAFPN neck, decoupled head; depth 0.33,
width 0.25, depthwise convolutions) and the ONNX initializers are loaded into it convolution by
convolution, in execution order (:func:`load_onnx_weights`), checked against onnxruntime on the
same input (:func:`check_against_onnx`).

The waste model (:class:`WasteDetX`) keeps everything up to the head's class and box towers
(pretrained), drops the objectness branch, and gets a new class layer of ``num_classes`` logits
(no objectness: the class score alone ranks, as in the project's WasteDet, so training uses the
same task-aligned loss). The box layer keeps YOLOX's pretrained parameterisation
(``cx = (tx + gx) * s``, ``w = exp(tw) * s``). Input is RGB in [0, 1], as every model of the
project's runtime takes: YOLOX's BGR 0-255 convention is folded into the first convolution's
weights. Without BatchNorm the network trains as with frozen statistics.
"""

from __future__ import annotations

from pathlib import Path

import numpy as np
import torch
from torch import nn
from torch.nn import functional as F

STRIDES = (8, 16, 32)
NANO_DEPTH, NANO_WIDTH = 0.33, 0.25


class BaseConv(nn.Sequential):
    """Convolution (with bias: its BatchNorm is folded in) + SiLU."""

    def __init__(self, c_in: int, c_out: int, k: int, s: int = 1, groups: int = 1):
        super().__init__(nn.Conv2d(c_in, c_out, k, s, (k - 1) // 2, groups=groups), nn.SiLU())


class DWConv(nn.Sequential):
    """Depthwise k x k then pointwise 1x1, each with SiLU."""

    def __init__(self, c_in: int, c_out: int, k: int, s: int = 1):
        super().__init__(BaseConv(c_in, c_in, k, s, groups=c_in), BaseConv(c_in, c_out, 1))


class Bottleneck(nn.Module):
    def __init__(self, c_in: int, c_out: int, shortcut: bool):
        super().__init__()
        self.conv1 = BaseConv(c_in, c_out, 1)
        self.conv2 = DWConv(c_out, c_out, 3)
        self.add = shortcut and c_in == c_out

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        y = self.conv2(self.conv1(x))
        return y + x if self.add else y


class CSPLayer(nn.Module):
    """Half the channels through ``n`` bottlenecks, the other half straight, merged by a 1x1."""

    def __init__(self, c_in: int, c_out: int, n: int, shortcut: bool = True):
        super().__init__()
        h = c_out // 2
        self.conv1 = BaseConv(c_in, h, 1)
        self.conv2 = BaseConv(c_in, h, 1)
        self.m = nn.Sequential(*(Bottleneck(h, h, shortcut) for _ in range(n)))
        self.conv3 = BaseConv(2 * h, c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        a = self.conv1(x)
        b = self.conv2(x)
        return self.conv3(torch.cat([self.m(a), b], 1))


class SPPBottleneck(nn.Module):
    def __init__(self, c_in: int, c_out: int, ks=(5, 9, 13)):
        super().__init__()
        h = c_in // 2
        self.conv1 = BaseConv(c_in, h, 1)
        self.pools = nn.ModuleList(nn.MaxPool2d(k, 1, k // 2) for k in ks)
        self.conv2 = BaseConv(h * (len(ks) + 1), c_out, 1)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        x = self.conv1(x)
        return self.conv2(torch.cat([x] + [p(x) for p in self.pools], 1))


class Focus(nn.Module):
    """Space to depth (2x2 pixels -> 4 x the channels), then a 3x3 convolution."""

    def __init__(self, c_in: int, c_out: int):
        super().__init__()
        self.conv = BaseConv(4 * c_in, c_out, 3)

    def forward(self, x: torch.Tensor) -> torch.Tensor:
        tl, tr = x[..., ::2, ::2], x[..., ::2, 1::2]
        bl, br = x[..., 1::2, ::2], x[..., 1::2, 1::2]
        return self.conv(torch.cat([tl, bl, tr, br], 1))


class Backbone(nn.Module):
    """CSPDarknet at YOLOX-Nano's depth and width: features at strides 8, 16, 32."""

    def __init__(self, depth: float = NANO_DEPTH, width: float = NANO_WIDTH):
        super().__init__()
        c, d = int(width * 64), max(round(depth * 3), 1)
        self.stem = Focus(3, c)
        self.dark2 = nn.Sequential(DWConv(c, 2 * c, 3, 2), CSPLayer(2 * c, 2 * c, d))
        self.dark3 = nn.Sequential(DWConv(2 * c, 4 * c, 3, 2), CSPLayer(4 * c, 4 * c, 3 * d))
        self.dark4 = nn.Sequential(DWConv(4 * c, 8 * c, 3, 2), CSPLayer(8 * c, 8 * c, 3 * d))
        self.dark5 = nn.Sequential(
            DWConv(8 * c, 16 * c, 3, 2),
            SPPBottleneck(16 * c, 16 * c),
            CSPLayer(16 * c, 16 * c, d, shortcut=False),
        )

    def forward(self, x: torch.Tensor) -> tuple[torch.Tensor, torch.Tensor, torch.Tensor]:
        x = self.dark2(self.stem(x))
        c3 = self.dark3(x)
        c4 = self.dark4(c3)
        return c3, c4, self.dark5(c4)


class PAFPN(nn.Module):
    """Top-down then bottom-up path over the three levels (YOLOX's neck)."""

    def __init__(self, depth: float = NANO_DEPTH, width: float = NANO_WIDTH):
        super().__init__()
        c3, c4, c5 = (int(width * c) for c in (256, 512, 1024))
        n = round(3 * depth)
        self.lateral_conv0 = BaseConv(c5, c4, 1)
        self.C3_p4 = CSPLayer(2 * c4, c4, n, False)
        self.reduce_conv1 = BaseConv(c4, c3, 1)
        self.C3_p3 = CSPLayer(2 * c3, c3, n, False)
        self.bu_conv2 = DWConv(c3, c3, 3, 2)
        self.C3_n3 = CSPLayer(2 * c3, c4, n, False)
        self.bu_conv1 = DWConv(c4, c4, 3, 2)
        self.C3_n4 = CSPLayer(2 * c4, c5, n, False)

    def forward(self, feats):
        x2, x1, x0 = feats
        up = lambda t, ref: F.interpolate(t, size=ref.shape[-2:], mode="nearest")  # noqa: E731
        fpn0 = self.lateral_conv0(x0)
        f0 = self.C3_p4(torch.cat([up(fpn0, x1), x1], 1))
        fpn1 = self.reduce_conv1(f0)
        pan2 = self.C3_p3(torch.cat([up(fpn1, x2), x2], 1))
        pan1 = self.C3_n3(torch.cat([self.bu_conv2(pan2), fpn1], 1))
        pan0 = self.C3_n4(torch.cat([self.bu_conv1(pan1), fpn0], 1))
        return pan2, pan1, pan0


class HeadLevel(nn.Module):
    """One level of the decoupled head: a 1x1 stem, then class and box towers of two DWConvs."""

    def __init__(self, c_in: int, num_classes: int, hidden: int, objectness: bool):
        super().__init__()
        self.stem = BaseConv(c_in, hidden, 1)
        self.cls_convs = nn.Sequential(DWConv(hidden, hidden, 3), DWConv(hidden, hidden, 3))
        self.cls_pred = nn.Conv2d(hidden, num_classes, 1)
        self.reg_convs = nn.Sequential(DWConv(hidden, hidden, 3), DWConv(hidden, hidden, 3))
        self.reg_pred = nn.Conv2d(hidden, 4, 1)
        self.obj_pred = nn.Conv2d(hidden, 1, 1) if objectness else None

    def forward(self, x: torch.Tensor):
        x = self.stem(x)
        cls = self.cls_pred(self.cls_convs(x))
        reg_feat = self.reg_convs(x)
        reg = self.reg_pred(reg_feat)
        if self.obj_pred is None:
            return cls, reg
        return cls, reg, self.obj_pred(reg_feat)


class YOLOXNano(nn.Module):
    """YOLOX-Nano. ``forward`` returns per level (class logits (B, C, h, w), raw box (B, 4, h,
    w)) and, with ``objectness``, the objectness logits (B, 1, h, w) third."""

    def __init__(self, num_classes: int = 80, objectness: bool = True):
        super().__init__()
        self.num_classes = num_classes
        self.strides = STRIDES
        self.backbone = Backbone()
        self.neck = PAFPN()
        chans = [int(NANO_WIDTH * c) for c in (256, 512, 1024)]
        hidden = int(256 * NANO_WIDTH)
        self.head = nn.ModuleList(HeadLevel(c, num_classes, hidden, objectness) for c in chans)

    def forward(self, x: torch.Tensor):
        return [h(f) for h, f in zip(self.head, self.neck(self.backbone(x)), strict=True)]

    @staticmethod
    def decode(raw: torch.Tensor, points: torch.Tensor, stride: torch.Tensor) -> torch.Tensor:
        """Raw boxes (B, A, 4) -> xyxy pixels (B, A, 4); ``points`` are cell centres (A, 2).

        YOLOX: centre ``(t + g) * s`` with ``g`` the cell's corner, size ``exp(t) * s``."""
        s = stride[:, None]
        c = points + (raw[..., :2] - 0.5) * s
        half = torch.exp(raw[..., 2:].clamp(max=8.0)) * s * 0.5
        return torch.cat([c - half, c + half], -1)


ARCH = "wastedetx"  # the ``arch`` metadata of an exported WasteDetX
ACTIVATIONS = {"silu": nn.SiLU, "relu": nn.ReLU}  # the ``activation`` metadata; default silu


def set_activation(model: nn.Module, name: str) -> nn.Module:
    """Every activation of ``model`` replaced by ``name`` (``silu``, YOLOX's own, or ``relu``),
    in place; the weights are untouched. Why ReLU: onnxruntime fuses it into the convolutions,
    while SiLU runs as a separate pass over every feature map (a fifth of the inference on this
    CPU), so a ReLU network is faster at the same size; it has to be trained as such (the SiLU
    weights read with ReLU find nothing)."""
    if name not in ACTIVATIONS:
        raise ValueError(f"activation {name!r}: expected one of {', '.join(ACTIVATIONS)}")
    kinds = tuple(ACTIVATIONS.values())
    for parent in model.modules():
        for key, child in parent.named_children():
            if isinstance(child, kinds):
                setattr(parent, key, ACTIVATIONS[name]())
    model.activation = name
    return model


def activation_of(model: nn.Module) -> str:
    """``silu`` or ``relu``: the activation ``model`` runs (as set by :func:`set_activation`)."""
    return getattr(model, "activation", "silu")


class WasteDetX(YOLOXNano):
    """The bundled real-image waste detector: YOLOX-Nano's backbone, neck and head towers, a
    class layer of the waste classes, no objectness (see the module docstring)."""

    def __init__(self, num_classes: int = 4):
        super().__init__(num_classes, objectness=False)
        self.reset_classes(num_classes)

    def reset_classes(self, num_classes: int, prior: float = 0.01) -> None:
        """A fresh class layer of ``num_classes`` (fine-tuning to another set of classes)."""
        self.num_classes = num_classes
        for lvl in self.head:
            lvl.cls_pred = nn.Conv2d(lvl.cls_pred.in_channels, num_classes, 1)
            nn.init.normal_(lvl.cls_pred.weight, std=0.01)
            nn.init.constant_(lvl.cls_pred.bias, float(np.log(prior / (1 - prior))))


def _convs_in_execution_order(model: nn.Module, imgsz: tuple[int, int]) -> list[nn.Conv2d]:
    order: list[nn.Conv2d] = []
    hooks = [
        m.register_forward_hook(lambda m, *_: order.append(m))
        for m in model.modules()
        if isinstance(m, nn.Conv2d)
    ]
    with torch.no_grad():
        model(torch.zeros(1, 3, *imgsz))
    for h in hooks:
        h.remove()
    return order


def load_onnx_weights(model: YOLOXNano, onnx_path: str | Path, bgr255: bool = True) -> None:
    """Copy an ONNX export's convolution weights into ``model``, in execution order, checking
    every shape: an official YOLOX-Nano export into a ``YOLOXNano(80, objectness=True)``, whose
    first convolution is rescaled (``bgr255``) so that the model takes RGB in [0, 1] instead of
    the export's BGR 0-255, or an exported WasteDetX into a WasteDetX (``bgr255=False``)."""
    import onnx
    from onnx import numpy_helper

    g = onnx.load(str(onnx_path)).graph
    inits = {i.name: numpy_helper.to_array(i) for i in g.initializer}
    nodes = [n for n in g.node if n.op_type == "Conv"]
    convs = _convs_in_execution_order(model, (64, 64))
    if len(nodes) != len(convs):
        raise ValueError(f"{onnx_path}: {len(nodes)} convolutions, the model has {len(convs)}")
    for i, (node, conv) in enumerate(zip(nodes, convs, strict=True)):
        w = inits[node.input[1]]
        b = inits[node.input[2]].copy() if len(node.input) > 2 else np.zeros(w.shape[0], np.float32)
        if tuple(w.shape) != tuple(conv.weight.shape):
            raise ValueError(f"conv {i} ({node.name}): {w.shape} vs {tuple(conv.weight.shape)}")
        if i == 0 and bgr255:  # 12 input channels = 4 pixel phases x BGR; take RGB / 255 instead
            w = w.reshape(w.shape[0], 4, 3, *w.shape[2:])[:, :, ::-1].reshape(w.shape) * 255.0
        with torch.no_grad():
            conv.weight.copy_(torch.from_numpy(np.ascontiguousarray(w)))
            conv.bias.copy_(torch.from_numpy(b))


def check_against_onnx(model: YOLOXNano, onnx_path: str | Path, seed: int = 0) -> float:
    """Largest absolute difference between ``model`` and the ONNX export on one random image
    (the export's decoded layout: tx ty tw th, sigmoid obj, sigmoid classes)."""
    from wastedepth.detect.runtime import OnnxModel  # the project's one onnxruntime user

    onnx_model = OnnxModel(onnx_path, providers=["CPUExecutionProvider"])
    h, w = onnx_model.input.shape[2], onnx_model.input.shape[3]
    bgr = np.random.default_rng(seed).uniform(0, 255, (1, 3, h, w)).astype(np.float32)
    ref = onnx_model.run(bgr)[0]
    rgb = torch.from_numpy(bgr[:, ::-1].copy() / 255.0)
    model.eval()
    with torch.no_grad():
        outs = model(rgb)
    mine = torch.cat(
        [torch.cat([r, o.sigmoid(), c.sigmoid()], 1).flatten(2) for c, r, o in outs], 2
    ).transpose(1, 2)
    return float(np.abs(mine.numpy() - ref).max())


def from_yolox_onnx(onnx_path: str | Path, num_classes: int = 4) -> WasteDetX:
    """A WasteDetX started from a YOLOX-Nano COCO export (class layers fresh)."""
    coco = YOLOXNano(80, objectness=True)
    load_onnx_weights(coco, onnx_path)
    model = WasteDetX(num_classes)
    own = model.state_dict()
    own.update({k: v for k, v in coco.state_dict().items() if k in own and v.shape == own[k].shape})
    model.load_state_dict(own)
    return model


def from_onnx(onnx_path: str | Path) -> tuple[WasteDetX, tuple[str, ...] | None, int]:
    """A WasteDetX from an ONNX file, its class names and the training steps behind it: an
    exported WasteDetX (``arch`` metadata; the bundled model) with all its weights, or a
    YOLOX-Nano COCO export (names None: its class layers are fresh, 0 steps)."""
    import onnx

    meta = {p.key: p.value for p in onnx.load(str(onnx_path), load_external_data=False)
            .metadata_props}  # fmt: skip
    if meta.get("arch") != ARCH:
        return from_yolox_onnx(onnx_path), None, 0
    from wastedepth.detect.names import parse_metadata_names

    names = parse_metadata_names(meta["names"])
    model = set_activation(WasteDetX(len(names)), meta.get("activation", "silu"))
    load_onnx_weights(model, onnx_path, bgr255=False)
    return model, names, int(meta.get("train_steps") or 0)
