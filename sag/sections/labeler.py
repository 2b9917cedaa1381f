"""The labeler's configuration: every knob of flow, classifier, cut, post-processing,
carry-forward and Mask R-CNN fine-tuning, validated in one place."""

from __future__ import annotations

from dataclasses import dataclass
from typing import Literal

from sag.sections import check_choices

FLOW_METHODS = ("dis", "farneback")
MASKRCNN_VARIANTS = ("resnet50_fpn", "mobilenet_v3_fpn", "resnet18_fpn_small")
MASKRCNN_TRAINABLE = ("all", "mask_head")


@dataclass(frozen=True)
class LabelerConfig:
    """Configuration of the labeler's algorithms (paper sections 4.3-4.4).

    Attributes:
        flow_method: optical flow backend, ``"dis"`` (OpenCV DIS medium, 17 ms at
            640x480) or ``"farneback"`` (slower); FlowNet2 in the paper.
        work_width: width of the grid SLIC and the normalized cut run on; the
            full-resolution flow and depth are area-downsampled to it and the chosen
            segment is upsampled and refined at full resolution.
        work_height: height of that grid.
        classifier_width: width of the flow the classifier reads (u, v, magnitude).
        classifier_height: height of the flow the classifier reads.
        classifier_threshold: a pair is accepted when P(exactly one object moved) is at
            least this.
        move_threshold_m: an object "moved" (classifier ground truth) when its position
            changed by more than this many metres.
        flow_scale_px: the classifier divides flow vectors (full-resolution pixels) by this.
        n_superpixels: SLIC superpixels requested over the foreground of the work grid.
        slic_compactness: SLIC compactness (colour/flow versus space trade-off).
        slic_flow_weight: weight of the flow channels (per full-resolution pixel) in SLIC.
        slic_color_weight: weight of the Lab colour channels (per Lab unit) in SLIC.
        ncut_threshold: a subgraph is not cut further when its N-cut value exceeds this.
        ncut_num_cuts: candidate cuts tried per 2-way split.
        ncut_sigma_px: RAG edge weight exp(-|mean flow_i - mean flow_j|^2 / sigma^2),
            flow in full-resolution pixels.
        motion_threshold_px: a segment is moving when its mean flow magnitude (full
            resolution pixels) exceeds this.
        min_mask_area_px: smallest accepted mask (full-resolution pixels).
        max_mask_area_px: largest accepted mask (full-resolution pixels).
        max_action_dist_px: the segment must come within this many full-resolution
            pixels of the action's start pixel.
        morph_kernel_px: side of the square structuring element of the open/close.
        table_tolerance_m: pixels within this distance (depth, metres) of the fitted
            table plane are background and cannot belong to an object.
        table_min_inliers: smallest fraction of pixels on the fitted plane for the table
            gate to be used at all.
        depth_tolerance_m: mask pixels whose depth differs from the mask's median depth by
            more than this are dropped.
        grasp_depth_change_m: for a successful grasp, pixels whose depth grew by more
            than this belong to the removed object.
        grasp_color_change: ... or whose colour changed by more than this (max over RGB).
        frame_diff_threshold: grey-level difference of the SBI frame-difference baseline.
        push_label: how a push's mask is made: ``rigid``, the default (the motion cues' changed pixels seed
            a search for the object's planar rigid motion; the mask is the pixels that move with
            it, completed by a watershed; ``labeler.rigid``; mean IoU 0.80 against the simulator at
            0.54-0.57 labels per push, ``results/segmentation/labels-r5/``), ``motion`` (motion cues at full resolution:
            the pixels of I_t whose colour or depth changed, near the action, grown over the
            foreground of their own colour; ``labeler.masks.motion_cue_mask``) or ``ncut`` (flow
            superpixels and the normalized cut on the work grid, the paper's; 0.63 mean IoU on
            the pushes that moved one object, against 0.81 for ``motion``, on the classifier's
            episodes of the segmentation experiment, which are never labelled).
        motion_color_change: ``motion``: a pixel changed when its CIE Lab colour moved by more
            than this (OpenCV's 8-bit Lab units) ...
        motion_depth_change_m: ... or its depth by more than this.
        motion_grow_color: ``motion``: the changed pixels grow over foreground pixels of I_t
            within this Lab distance of their median colour (the rest of the pushed object).
        rigid_color_tol: ``rigid``: a pixel agrees with I_t+1 where its Lab colour is within this ...
        rigid_depth_tol_m: ... and its depth within this.
        rigid_max_shift_m: ``rigid``: the motion search's largest shift per axis (camera X, Y).
        rigid_max_turn_deg: ``rigid``: its largest turn about the vertical.
        rigid_min_score: ``rigid``: no label when the best motion explains less than this share
            of the changed pixels near the push.
        rigid_min_fit: ``rigid``: no label when less than this share of the mask moves with it.
        rigid_min_shift_m: ``rigid``: no label when the motion's shift is shorter than this.
        carry_forward: carry masks of objects that did not move to later frames.
        carry_flow_threshold_px: a carried-mask pixel is "moving" above this magnitude.
        carry_max_moving_fraction: a carried mask is dropped when more than this
            fraction of its pixels is moving.
        carry_max_age: carried masks older than this many steps are dropped.
        clf_epochs: classifier training epochs.
        clf_lr: classifier Adam learning rate.
        clf_batch_size: classifier mini-batch size.
        clf_val_fraction: held-out fraction for precision, recall and ROC AUC.
        maskrcnn_variant: ``"resnet50_fpn"`` (the paper's), ``"mobilenet_v3_fpn"`` (stride 32 only:
            unfit for 15-45 px blocks) or ``"resnet18_fpn_small"`` (strides 4-32, anchors 8-128 px).
        maskrcnn_lr: SGD learning rate (paper: 0.0005).
        maskrcnn_momentum: SGD momentum (paper: 0.9).
        maskrcnn_weight_decay: SGD weight decay (paper: 1e-4).
        maskrcnn_iterations: fine-tuning iterations (paper: 150-250).
        maskrcnn_batch_size: images per iteration.
        maskrcnn_min_size: Mask R-CNN's resize min side (480 keeps 640x480 as is).
        maskrcnn_max_size: Mask R-CNN's resize max side.
        maskrcnn_detections: most detections per image.
        maskrcnn_score_thresh: score below which predictions are discarded.
        maskrcnn_proposals: RPN proposals kept after NMS while training (half of them at
            test time); torchvision's default 2000 (1000). Fewer is faster on a CPU.
        maskrcnn_roi_batch: RoIs sampled per image for the box and mask heads while
            training (torchvision: 512).
        maskrcnn_warmup: iterations of linear learning-rate warm-up from lr / 1000.
        maskrcnn_trainable: ``all`` (the paper) or ``mask_head`` (only the mask head and
            predictor learn). Self-labels hold one or a few objects per image, so training
            the detector on them teaches it that every other object is background;
            ``mask_head`` keeps the initial segmenter's proposals and boxes.
        maskrcnn_clip_grad: gradient-norm clip; a non-finite loss skips its step (more
            than 10 stop the training with an error).
        consumer: this worker's consumer name in the Redis group ("" = ``<hostname>-<pid>``).
        read_count: stream entries read per XREADGROUP.
        claim_idle_ms: entries pending on another consumer for longer than this are claimed
            (a labeler that died mid-batch); keep it above the slowest pair's labelling time.
        output_dir: where labels go ("" = ``runs/<run_id>/labels``); each worker writes
            ``<output_dir>/<consumer>/`` (COCO dataset, manifest, classifier samples).
        classifier_path: a trained single-object-motion classifier ("" = ``<output_dir>/classifier.pt``
            if it exists); without one the filter is off and every pair goes to the cut.
        classifier_samples_every: write the classifier's training samples (downsampled flow,
            task features, simulator label) in shards of this many pairs.
        coco_shard_images: the live labeler's COCO dataset is written in shards of this many
            images (``coco/shards/annotations-<k>.json``); only the open shard is held in memory
            and rewritten per label, so a long run's labeler neither grows nor slows down.
    """

    flow_method: str = "dis"
    work_width: int = 160
    work_height: int = 120
    classifier_width: int = 32
    classifier_height: int = 24
    classifier_threshold: float = 0.5
    move_threshold_m: float = 0.01
    flow_scale_px: float = 10.0
    n_superpixels: int = 150
    slic_compactness: float = 10.0
    slic_flow_weight: float = 2.0
    slic_color_weight: float = 1.0
    ncut_threshold: float = 0.1
    ncut_num_cuts: int = 10
    ncut_sigma_px: float = 3.0
    motion_threshold_px: float = 2.0
    min_mask_area_px: int = 150
    max_mask_area_px: int = 40000
    max_action_dist_px: float = 150.0
    morph_kernel_px: int = 5
    table_tolerance_m: float = 0.006
    table_min_inliers: float = 0.2
    depth_tolerance_m: float = 0.03
    grasp_depth_change_m: float = 0.01
    grasp_color_change: int = 40
    frame_diff_threshold: int = 25
    push_label: Literal["rigid", "motion", "ncut"] = "rigid"
    motion_color_change: float = 20.0
    motion_depth_change_m: float = 0.01
    motion_grow_color: float = 12.0
    rigid_color_tol: float = 15.0
    rigid_depth_tol_m: float = 0.006
    rigid_max_shift_m: float = 0.12
    rigid_max_turn_deg: float = 45.0
    rigid_min_score: float = 0.6
    rigid_min_fit: float = 0.5
    rigid_min_shift_m: float = 0.03
    carry_forward: bool = True
    carry_flow_threshold_px: float = 1.0
    carry_max_moving_fraction: float = 0.1
    carry_max_age: int = 20
    clf_epochs: int = 30
    clf_lr: float = 1e-3
    clf_batch_size: int = 32
    clf_val_fraction: float = 0.25
    maskrcnn_variant: str = "resnet50_fpn"
    maskrcnn_lr: float = 0.0005
    maskrcnn_momentum: float = 0.9
    maskrcnn_weight_decay: float = 1e-4
    maskrcnn_iterations: int = 200
    maskrcnn_batch_size: int = 2
    maskrcnn_min_size: int = 480
    maskrcnn_max_size: int = 640
    maskrcnn_detections: int = 100
    maskrcnn_score_thresh: float = 0.5
    maskrcnn_proposals: int = 2000
    maskrcnn_roi_batch: int = 512
    maskrcnn_warmup: int = 50
    maskrcnn_trainable: str = "all"
    maskrcnn_clip_grad: float = 10.0
    consumer: str = ""
    read_count: int = 4
    claim_idle_ms: int = 60_000
    output_dir: str = ""
    classifier_path: str = ""
    classifier_samples_every: int = 50
    coco_shard_images: int = 200

    def __post_init__(self) -> None:
        check_choices(self)
        _check(self.motion_color_change > 0 and self.motion_grow_color > 0, "motion_* colour thresholds must be > 0")
        _check(self.flow_method in FLOW_METHODS, f"flow_method must be one of {FLOW_METHODS}, got {self.flow_method!r}")
        _check(
            self.maskrcnn_trainable in MASKRCNN_TRAINABLE,
            f"maskrcnn_trainable must be one of {MASKRCNN_TRAINABLE}, got {self.maskrcnn_trainable!r}",
        )
        _check(
            self.maskrcnn_variant in MASKRCNN_VARIANTS,
            f"maskrcnn_variant must be one of {MASKRCNN_VARIANTS}, got {self.maskrcnn_variant!r}",
        )
        for name in (
            "work_width",
            "work_height",
            "classifier_width",
            "classifier_height",
            "n_superpixels",
            "ncut_num_cuts",
            "min_mask_area_px",
            "morph_kernel_px",
            "carry_max_age",
            "clf_epochs",
            "clf_batch_size",
            "maskrcnn_iterations",
            "maskrcnn_batch_size",
            "maskrcnn_min_size",
            "maskrcnn_max_size",
            "maskrcnn_detections",
            "maskrcnn_proposals",
            "maskrcnn_roi_batch",
            "coco_shard_images",
        ):
            _check(getattr(self, name) >= 1, f"{name} must be >= 1, got {getattr(self, name)}")
        for name in (
            "move_threshold_m",
            "flow_scale_px",
            "slic_compactness",
            "ncut_sigma_px",
            "max_action_dist_px",
            "table_tolerance_m",
            "depth_tolerance_m",
            "grasp_depth_change_m",
            "maskrcnn_lr",
            "clf_lr",
            "maskrcnn_clip_grad",
            "rigid_color_tol",
            "rigid_depth_tol_m",
            "rigid_max_shift_m",
            "rigid_max_turn_deg",
            "rigid_min_shift_m",
        ):
            _check(getattr(self, name) > 0, f"{name} must be > 0, got {getattr(self, name)}")
        for name in (
            "slic_flow_weight",
            "slic_color_weight",
            "ncut_threshold",
            "motion_threshold_px",
            "carry_flow_threshold_px",
            "maskrcnn_weight_decay",
            "grasp_color_change",
            "frame_diff_threshold",
        ):
            _check(getattr(self, name) >= 0, f"{name} must be >= 0, got {getattr(self, name)}")
        for name in (
            "classifier_threshold",
            "table_min_inliers",
            "carry_max_moving_fraction",
            "maskrcnn_momentum",
            "maskrcnn_score_thresh",
            "rigid_min_score",
            "rigid_min_fit",
        ):
            _check(0.0 <= getattr(self, name) <= 1.0, f"{name} must be in [0, 1], got {getattr(self, name)}")
        _check(0.0 < self.clf_val_fraction < 1.0, f"clf_val_fraction must be in (0, 1), got {self.clf_val_fraction}")
        _check(
            self.max_mask_area_px > self.min_mask_area_px,
            f"max_mask_area_px ({self.max_mask_area_px}) must exceed " f"min_mask_area_px ({self.min_mask_area_px})",
        )
        _check(
            self.maskrcnn_max_size >= self.maskrcnn_min_size,
            f"maskrcnn_max_size ({self.maskrcnn_max_size}) must be >= " f"maskrcnn_min_size ({self.maskrcnn_min_size})",
        )


def _check(ok: bool, message: str) -> None:
    if not ok:
        raise ValueError(f"LabelerConfig: {message}")
