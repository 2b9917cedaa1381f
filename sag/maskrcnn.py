"""Mask R-CNN transfer learning on the self-labelled COCO set (paper section 4.4).

No pretrained weights exist offline, so every variant starts from random weights or from
one of this project's checkpoints.  Checkpoints are plain state dicts plus a metadata
dict of scalars, loadable with ``torch.load(..., weights_only=True)``.
"""

from __future__ import annotations

import logging
import os
import time
from pathlib import Path
from typing import Any

import cv2
import numpy as np
import torch
from torch import nn
from pycocotools import mask as mask_util
from torchvision.models.detection import MaskRCNN, maskrcnn_resnet50_fpn
from torchvision.models.detection.anchor_utils import AnchorGenerator
from torchvision.models.detection.backbone_utils import mobilenet_backbone, resnet_fpn_backbone
from torchvision.models.detection.faster_rcnn import FastRCNNPredictor, TwoMLPHead
from torchvision.models.detection.mask_rcnn import MaskRCNNHeads, MaskRCNNPredictor
from torchvision.models.detection.roi_heads import RoIHeads
from torchvision.models.detection.rpn import RegionProposalNetwork
from torchvision.ops import box_area
from torchvision.ops.feature_pyramid_network import FeaturePyramidNetwork, LastLevelMaxPool

from sag.coco import encode_rle_bytes, load_dataset
from sag.sections.labeler import MASKRCNN_VARIANTS, LabelerConfig

log = logging.getLogger(__name__)

#: a target box with this label marks an object that carries no label (a COCO ``iscrowd``
#: region: the heightmap says something stands there, no mask says what): anchors and proposals
#: lying mostly on it are left out of the RPN and box losses instead of being taught as
#: background; it is never a positive. Its mask (all of the region) only follows the resizing.
IGNORE_LABEL = -1
#: an anchor or proposal with at least this fraction of its area inside an ignored region is
#: ignored (unless it matched a labelled object)
IGNORE_OVERLAP = 0.5
#: ``resnet18_fpn_small``: FPN channels and box-head width
SMALL_FPN_CHANNELS = 128
SMALL_BOX_HEAD = 512


def ignored(boxes: torch.Tensor, regions: torch.Tensor, overlap: float = IGNORE_OVERLAP) -> torch.Tensor:
    """``(N,)`` bool: the fraction of each of ``boxes`` (x1, y1, x2, y2) inside one of ``regions``
    is at least ``overlap``."""
    if regions.numel() == 0 or boxes.numel() == 0:
        return torch.zeros(boxes.shape[0], dtype=torch.bool, device=boxes.device)
    lt = torch.maximum(boxes[:, None, :2], regions[None, :, :2])
    rb = torch.minimum(boxes[:, None, 2:], regions[None, :, 2:])
    inter = (rb - lt).clamp(min=0).prod(dim=2)
    frac = inter / box_area(boxes).clamp(min=1e-6)[:, None]
    return frac.max(dim=1).values >= overlap


class IgnoringRPN(RegionProposalNetwork):
    """torchvision's RPN, with target boxes labelled :data:`IGNORE_LABEL` left out of the
    matching and the anchors lying mostly on them ignored (label -1: never sampled)."""

    def assign_targets_to_anchors(self, anchors, targets):
        labels, matched = [], []
        for anchors_i, t in zip(anchors, targets):
            keep = t["labels"] != IGNORE_LABEL
            (lab,), (box,) = super().assign_targets_to_anchors([anchors_i], [{"boxes": t["boxes"][keep]}])
            if not bool(keep.all()):
                lab[(lab == 0) & ignored(anchors_i, t["boxes"][~keep])] = -1.0
            labels.append(lab)
            matched.append(box)
        return labels, matched


class IgnoringRoIHeads(RoIHeads):
    """torchvision's RoI heads, with target boxes labelled :data:`IGNORE_LABEL` left out of the
    matching and the proposals lying mostly on them ignored (label -1: never sampled); the
    matched indices still index every target (the masks of the labelled ones)."""

    def assign_targets_to_proposals(self, proposals, gt_boxes, gt_labels):
        idxs, labels = [], []
        for props, boxes, labs in zip(proposals, gt_boxes, gt_labels):
            keep = labs != IGNORE_LABEL
            real = torch.nonzero(keep).flatten()
            (idx,), (lab,) = super().assign_targets_to_proposals([props], [boxes[real]], [labs[real]])
            if len(real) < len(labs):
                lab[(lab == 0) & ignored(props, boxes[~keep])] = -1
            idxs.append(real[idx] if len(real) else idx)
            labels.append(lab)
        return idxs, labels


def with_ignore_regions(model: MaskRCNN) -> MaskRCNN:
    """Let ``model`` train on targets holding :data:`IGNORE_LABEL` boxes (no new weights: the
    same state dict loads either way)."""
    model.rpn.__class__ = IgnoringRPN
    model.roi_heads.__class__ = IgnoringRoIHeads
    return model


def build_model(
    variant: str = "resnet50_fpn",
    num_classes: int = 2,
    min_size: int = 480,
    max_size: int = 640,
    detections: int = 100,
    proposals: int = 2000,
    roi_batch: int = 512,
) -> MaskRCNN:
    """A randomly initialised Mask R-CNN (``weights=None, weights_backbone=None``).

    ``proposals`` / ``roi_batch``: RPN proposals after NMS while training (half at test
    time) and RoIs sampled per image for the heads (torchvision's defaults: 2000 / 512).
    """
    kw = dict(
        min_size=min_size,
        max_size=max_size,
        box_detections_per_img=detections,
        rpn_pre_nms_top_n_train=proposals,
        rpn_post_nms_top_n_train=proposals,
        rpn_pre_nms_top_n_test=max(1, proposals // 2),
        rpn_post_nms_top_n_test=max(1, proposals // 2),
        box_batch_size_per_image=roi_batch,
    )
    return with_ignore_regions(_build(variant, num_classes, kw))


def _build(variant: str, num_classes: int, kw: dict[str, Any]) -> MaskRCNN:
    if variant == "resnet50_fpn":
        return maskrcnn_resnet50_fpn(weights=None, weights_backbone=None, num_classes=num_classes, **kw)
    if variant == "mobilenet_v3_fpn":
        # torchvision freezes BatchNorm by default (FrozenBatchNorm2d: identity statistics for
        # random weights), which suits a pretrained backbone only: trained from scratch it
        # collapsed to one constant score. Train the normalisation, as torchvision does for
        # maskrcnn_resnet50_fpn without weights.
        backbone = mobilenet_backbone(
            backbone_name="mobilenet_v3_large", weights=None, fpn=True, trainable_layers=6, norm_layer=nn.BatchNorm2d
        )
        anchors = AnchorGenerator(sizes=((32, 64, 128, 256, 512),) * 3, aspect_ratios=((0.5, 1.0, 2.0),) * 3)
        return MaskRCNN(backbone, num_classes=num_classes, rpn_anchor_generator=anchors, **kw)
    if variant == "resnet18_fpn_small":
        # objects of 10-50 px (toy blocks are 15-45 px in the 640 x 480 camera): FPN levels at
        # strides 4, 8, 16 and 32 (ResNet-18's four stages) with one anchor size each, 8-64 px, and
        # 128 px on the pooled level; BatchNorm trained (random weights, as above). 128 FPN
        # channels, a 512-wide box head and a 128-channel mask head (torchvision: 256 / 1024 / 256)
        # make a training iteration 2.3x cheaper on 2 cores (1.8 s against 4.2 s for two images
        # at min_size 240) for two classes of simple objects.
        backbone = resnet_fpn_backbone(
            backbone_name="resnet18",
            weights=None,
            trainable_layers=5,
            returned_layers=[1, 2, 3, 4],
            norm_layer=nn.BatchNorm2d,
        )
        ch, rep = SMALL_FPN_CHANNELS, SMALL_BOX_HEAD
        backbone.fpn = FeaturePyramidNetwork([64, 128, 256, 512], ch, extra_blocks=LastLevelMaxPool())
        backbone.out_channels = ch
        anchors = AnchorGenerator(sizes=((8,), (16,), (32,), (64,), (128,)), aspect_ratios=((0.5, 1.0, 2.0),) * 5)
        return MaskRCNN(
            backbone,
            num_classes=None,
            rpn_anchor_generator=anchors,
            box_head=TwoMLPHead(ch * 7 * 7, rep),
            box_predictor=FastRCNNPredictor(rep, num_classes),
            mask_head=MaskRCNNHeads(ch, (ch,) * 4, 1),
            mask_predictor=MaskRCNNPredictor(ch, ch, num_classes),
            **kw,
        )
    raise ValueError(f"unknown variant {variant!r}; choose one of {MASKRCNN_VARIANTS}")


class CocoDataset(torch.utils.data.Dataset):
    """Images with at least one instance from a :class:`sag.coco.CocoWriter` dir; ``iscrowd``
    annotations (objects without a label) become :data:`IGNORE_LABEL` targets."""

    def __init__(self, coco_dir: str) -> None:
        data = load_dataset(coco_dir)
        by_image: dict[int, list[dict[str, Any]]] = {}
        for ann in data["annotations"]:
            by_image.setdefault(ann["image_id"], []).append(ann)
        self.coco_dir = coco_dir
        self.items = [
            (img, by_image[img["id"]])
            for img in data["images"]
            if any(not a.get("iscrowd") for a in by_image.get(img["id"], []))
        ]

    def __len__(self) -> int:
        return len(self.items)

    def __getitem__(self, idx: int) -> tuple[torch.Tensor, dict[str, torch.Tensor]]:
        img, anns = self.items[idx]
        bgr = cv2.imread(os.path.join(self.coco_dir, img["file_name"]), cv2.IMREAD_COLOR)
        if bgr is None:
            raise FileNotFoundError(os.path.join(self.coco_dir, img["file_name"]))
        rgb = torch.from_numpy(cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)).permute(2, 0, 1)
        masks = np.stack([mask_util.decode(encode_rle_bytes(a["segmentation"])) for a in anns])
        boxes = [[x, y, x + max(w, 1.0), y + max(h, 1.0)] for x, y, w, h in (a["bbox"] for a in anns)]
        target = {
            "boxes": torch.tensor(boxes, dtype=torch.float32),
            "labels": torch.tensor(
                [IGNORE_LABEL if a.get("iscrowd") else a["category_id"] for a in anns], dtype=torch.int64
            ),
            "masks": torch.from_numpy(masks.astype(np.uint8)),
        }
        return rgb.float() / 255.0, target


def save_checkpoint(model: MaskRCNN, path: str, meta: dict[str, Any], half: bool = False) -> None:
    """Write ``{"state_dict", "meta"}`` atomically; meta must hold plain scalars/lists.
    ``half``: floating-point tensors in half precision (for committing; loading restores the
    model's own precision)."""
    state = model.state_dict()
    if half:
        state = {k: (v.half() if v.is_floating_point() else v) for k, v in state.items()}
    tmp = path + ".tmp"
    torch.save({"state_dict": state, "meta": dict(meta)}, tmp)
    os.replace(tmp, path)


def export_half(src: str, dst: str) -> str:
    """Copy checkpoint ``src`` to ``dst`` with its floating-point tensors in half precision and
    write ``dst.sha256`` (for committing: about half the bytes; loading restores the model's own
    precision). Returns the digest."""
    from sag.integrity import write_sha256

    blob = torch.load(src, map_location="cpu", weights_only=True)
    state = {k: (v.half() if v.is_floating_point() else v) for k, v in blob["state_dict"].items()}
    Path(dst).parent.mkdir(parents=True, exist_ok=True)
    tmp = dst + ".tmp"
    torch.save({"state_dict": state, "meta": dict(blob["meta"])}, tmp)
    os.replace(tmp, dst)
    return write_sha256(dst)


def load_checkpoint(
    path: str, device: str = "cpu", proposals: int | None = None, roi_batch: int | None = None
) -> tuple[MaskRCNN, dict[str, Any]]:
    """Rebuild the model a checkpoint describes and load its weights (weights_only=True).

    ``proposals`` / ``roi_batch`` override the checkpoint's (they shape no weights)."""
    blob = torch.load(path, map_location=device, weights_only=True)
    meta = blob["meta"]
    model = build_model(
        meta["variant"],
        int(meta["num_classes"]),
        int(meta["min_size"]),
        int(meta["max_size"]),
        int(meta.get("detections", 100)),
        int(proposals or meta.get("proposals", 2000)),
        int(roi_batch or meta.get("roi_batch", 512)),
    )
    model.load_state_dict(blob["state_dict"])
    return model.to(device), meta


def sgd_step(
    model: MaskRCNN,
    opt: torch.optim.Optimizer,
    sched: torch.optim.lr_scheduler.LRScheduler,
    params: list[torch.Tensor],
    images: list[torch.Tensor],
    targets: list[dict[str, torch.Tensor]],
    clip: float,
) -> dict[str, float] | None:
    """One clipped SGD step on a batch; ``{loss name: value}``, or None (no step taken, the
    schedule advanced) when the loss is not finite."""
    loss_dict = model(images, targets)
    loss = sum(loss_dict.values())
    opt.zero_grad()
    if not torch.isfinite(loss):
        sched.step()
        return None
    loss.backward()
    torch.nn.utils.clip_grad_norm_(params, clip)
    opt.step()
    sched.step()
    return {k: round(v.item(), 4) for k, v in loss_dict.items()}


def finetune(
    coco_dir: str, cfg: LabelerConfig, init_checkpoint: str | None, out_path: str, device: str = "cpu", seed: int = 0
) -> dict[str, Any]:
    """Fine-tune with SGD (the paper's lr/momentum/weight decay); returns the loss log."""
    torch.manual_seed(seed)
    data = CocoDataset(coco_dir)
    if len(data) == 0:
        raise ValueError(f"{coco_dir} holds no annotated images")
    variant = cfg.maskrcnn_variant
    if init_checkpoint:
        model, init_meta = load_checkpoint(init_checkpoint, device, cfg.maskrcnn_proposals, cfg.maskrcnn_roi_batch)
        variant = str(init_meta["variant"])
    else:
        model = build_model(
            cfg.maskrcnn_variant,
            2,
            cfg.maskrcnn_min_size,
            cfg.maskrcnn_max_size,
            cfg.maskrcnn_detections,
            cfg.maskrcnn_proposals,
            cfg.maskrcnn_roi_batch,
        ).to(device)
    if cfg.maskrcnn_trainable == "mask_head":
        for name, p in model.named_parameters():
            p.requires_grad_(name.startswith(("roi_heads.mask_head.", "roi_heads.mask_predictor.")))
    params = [p for p in model.parameters() if p.requires_grad]
    opt = torch.optim.SGD(
        params, lr=cfg.maskrcnn_lr, momentum=cfg.maskrcnn_momentum, weight_decay=cfg.maskrcnn_weight_decay
    )
    warmup = max(1, cfg.maskrcnn_warmup)  # linear warm-up from lr/1000, as torchvision's references
    sched = torch.optim.lr_scheduler.LambdaLR(opt, lambda it: min(1.0, 1e-3 + (1 - 1e-3) * it / warmup))
    rng = np.random.default_rng(seed)
    losses: list[float] = []
    skipped = 0
    t0 = time.perf_counter()
    model.train()
    if cfg.maskrcnn_trainable == "mask_head":
        model.backbone.eval()  # frozen: its BatchNorm statistics stay the initial segmenter's
    batch_size = min(cfg.maskrcnn_batch_size, len(data))
    for it in range(cfg.maskrcnn_iterations):
        idx = rng.choice(len(data), size=batch_size, replace=False)
        batch = [data[int(i)] for i in idx]
        images = [b[0].to(device) for b in batch]
        targets = [{k: v.to(device) for k, v in b[1].items()} for b in batch]
        parts = sgd_step(model, opt, sched, params, images, targets, cfg.maskrcnn_clip_grad)
        if parts is None:
            skipped += 1
            log.warning("finetune iteration %d: non-finite loss, step skipped", it + 1)
            if skipped > 10:
                raise RuntimeError(f"Mask R-CNN training diverged ({skipped} non-finite losses); lower the lr")
            continue
        losses.append(sum(parts.values()))
        log.info("finetune iteration %d/%d loss %.4f %s", it + 1, cfg.maskrcnn_iterations, losses[-1], parts)
    meta = {
        "variant": variant,
        "num_classes": 2,
        "min_size": int(model.transform.min_size[0]),
        "max_size": int(model.transform.max_size),
        "detections": int(model.roi_heads.detections_per_img),
        "iterations": cfg.maskrcnn_iterations,
        "batch_size": cfg.maskrcnn_batch_size,
        "proposals": int(model.rpn._post_nms_top_n["training"]),
        "trainable": cfg.maskrcnn_trainable,
        "roi_batch": int(model.roi_heads.fg_bg_sampler.batch_size_per_image),
        "images": len(data),
        "final_loss": losses[-1] if losses else float("nan"),
    }
    save_checkpoint(model, out_path, meta)
    return {
        "losses": losses,
        "seconds": time.perf_counter() - t0,
        "images": len(data),
        "images_seen": cfg.maskrcnn_iterations * batch_size,
        "checkpoint": out_path,
        "skipped_steps": skipped,
    }


class Segmenter:
    """A loaded Mask R-CNN: ``seg(rgb) -> (n, H, W) bool`` masks with score >= threshold."""

    def __init__(self, model: MaskRCNN, device: str, score_thresh: float) -> None:
        self.model = model.eval()
        self.device = device
        self.score_thresh = score_thresh

    def predict_with_scores(self, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
        """``(masks (n, H, W) bool, scores (n,) float32)`` for a uint8 ``(H, W, 3)`` image."""
        if rgb.ndim != 3 or rgb.shape[2] != 3 or rgb.dtype != np.uint8:
            raise ValueError(f"expected uint8 (H, W, 3), got {rgb.dtype} {rgb.shape}")
        x = torch.from_numpy(np.ascontiguousarray(rgb)).permute(2, 0, 1).float() / 255.0
        with torch.no_grad():
            out = self.model([x.to(self.device)])[0]
        keep = out["scores"] >= self.score_thresh
        masks = (out["masks"][keep, 0] > 0.5).cpu().numpy()
        return masks.reshape(-1, *rgb.shape[:2]), out["scores"][keep].cpu().numpy()

    def __call__(self, rgb: np.ndarray) -> np.ndarray:
        return self.predict_with_scores(rgb)[0]


def load_segmenter(path: str, device: str = "cpu", score_thresh: float = 0.5) -> Segmenter:
    """The actors' segmenter from a checkpoint written by :func:`finetune`."""
    model, _ = load_checkpoint(path, device)
    return Segmenter(model, device, score_thresh)


def predict_with_scores(segmenter: Segmenter, rgb: np.ndarray) -> tuple[np.ndarray, np.ndarray]:
    """Masks and scores of one image (see :meth:`Segmenter.predict_with_scores`)."""
    return segmenter.predict_with_scores(rgb)
