"""The object-detection controller (the paper's §2.2, §3.2.2): a RetinaNet-style detector of one class,
"the direction of movement", on the frozen shared encoder's c3–c5 maps, steered by a PID on the box.

**Labels** come from the recorded commands, one box per frame (:func:`label_boxes`). The paper's box is
896×360 px; taken on a 1280×720 camera image that is 0.7 of the width and 0.5 of the height, so the box
here is ``box_width``·W × ``box_height``·H of the encoder input (112×60 px at 160×120), vertically
centred. Horizontally it is **centred** when the robot drives straight and **shifted toward the turn in
proportion to ω**: a left turn (ω > 0) moves it left in the image. The gain: the shift reaches its
largest value, ``(1 − box_width) / 2`` of the width (24 px at 160 px: the box touches the image edge),
at ``|ω| = full_shift_w`` (1.5 rad/s, the controller range of :class:`~tng_studio.learning.heads.CommandScale`
and the expert's largest turn rate); beyond it the box stays at the edge. So the box centre is

    x_box = W/2 − clip(ω / full_shift_w, −1, 1) · (1 − box_width)/2 · W   pixels,

and :func:`turn_rate_of_box` inverts it. The shifted-image augmentation (``features.shift_image``) gets
the label of its corrected turn rate (``features.shift_label``).

**Model** (:class:`Detector`): a feature pyramid P3–P5 (lateral 1×1 convs on c3, c4, c5 to ``channels``
channels, nearest-neighbour top-down additions, a 3×3 conv on each level), a classification subnet and a
box subnet shared by all levels (``subnet_layers`` 3×3 conv + ReLU, then a 3×3 conv to A scores or 4A
box deltas), over anchors at every position of every level. The object has a single size, so every level
gets anchors of the label box's size and aspect, at ``anchor_scales`` (0.8, 1, 1.25): the stride-8 P3
grid localises finely, P5 sees the widest context. Loss: focal loss (α = 0.25, γ = 2) over anchors —
positive at IoU ≥ 0.5 with the label box (and the best anchor always), negative below 0.4, ignored
between — plus smooth-L1 on the positives' box deltas (weights 10, 10, 5, 5 as in Faster R-CNN), both
divided by the number of positives. Every FPN and subnet parameter is trained with SGD with momentum
(linear warm-up, cosine decay); the backbone stays frozen and shared, so the control loop runs the CNN
once per frame. Not built: RetinaNet's P6–P7 (the label box is 0.7 of the image wide, P5 covers it) and
non-maximum suppression (one box per frame).

Two departures from RetinaNet, because this "object" is not a local pattern but a property of the
whole view (the held-out effect of each is in docs/results/design-choices.md):

- **The view's gist** — c5's image-wide mean, projected on its first ``context_components`` (16)
  principal axes of the training frames and whitened — and **each position's coordinates** (CoordConv,
  in box-delta units) are appended to the input of every subnet conv. Each position of a conv sees a
  local patch only, so without them the box centre barely moves with the view. The whitening is what
  lets SGD learn from the gist: the raw channels are strongly correlated (an ill-conditioned
  covariance), on which SGD oscillates; whitened, it converges to the ridge solution's error.
- The encoder maps are standardised per channel with the training set's statistics (model buffers).

The defaults are small — 32 channels, one hidden layer per subnet (RetinaNet has 256 and four) —
because one class of one size needs little capacity: a wider, deeper head trains several times longer
for no better held-out error and a wider closed-loop lap.

**Decoding**: the highest-scoring anchor gives the box and its confidence (sigmoid of its score).

**Control** (:class:`DetectionController`): a PID on ``e = (x_box − x_centre) / W`` gives
``ω = −(kp·e + ki·∫e dt + kd·de/dt)``, clipped to ±``max_w``. The default ``kp`` is the inverse of the
labelling, ``full_shift_w / ((1 − box_width) / 2)`` = 10 rad/s per image width, so a correct box
reproduces the expert's turn rate; ``ki`` and ``kd`` default to 0 (the labels already are a closed-loop
command). ``v`` is the set speed (the demonstrations' median speed when driving straight) lowered in sharp
turns, linearly to ``min_speed_factor`` of it at ``|ω| = max_w``. Below ``min_confidence`` the
controller is *unsure*: it stops and says why (``controller.unsure``, ``controller.reason``,
``controller.last``). The confidence is lower on views unlike the training data, as the paper says,
but a similar-looking other building scores as high as the route itself: the threshold stops the robot
on views far outside the training data (tune it with the metrics' ``unsure_fraction`` and
``confidence_*``), not in a building it was not taught.

**Training data**: the c3–c5 maps of recorded frames, of a shifted copy and of a lighting + dropout copy
of each are cached as float16 in ``<project>/cache/maps/<encoder id>/pass-<id>.npz``, rebuilt when the
pass's frames change (:func:`.maps.cache_maps`); in the simulator also an offset view of each frame, rendered
off the route and labelled by the expert (:func:`.maps.cache_map_views`, as ``sim_views`` does for the pooled
features). Turning samples are drawn ``turn_weight`` times as often, as for the regression head. Both
matter in closed loop: demonstrations never leave the route, so without offset views a detector that
drifts has never seen where it is, and with few turning samples it learns to drive straight.

The package, one module a job: :mod:`.config` (settings), :mod:`.boxes` (labels, anchors, box
coding), :mod:`.model` (the network), :mod:`.maps` (the map cache and training data),
:mod:`.training` (loss, training loop, metrics) and :mod:`.controller` (driving, publishing and
loading). Import from ``tng_studio.learning.detection``, except the training caches: import those
from :mod:`.maps`. They render views in the simulator, and a robot that only drives with a detector
must not load the simulator to do it.
"""

from __future__ import annotations

from tng_studio.learning.detection.boxes import box_iou, decode_boxes, encode_boxes, label_boxes, make_anchors, turn_rate_of_box
from tng_studio.learning.detection.config import BOX_WEIGHTS, FORMAT_VERSION, KIND, LEVELS, MAPS_VERSION, DetectionConfig
from tng_studio.learning.detection.controller import ControlConfig, Detection, DetectionController, load_detection, model_payload
from tng_studio.learning.detection.model import Detector, Subnet
from tng_studio.learning.detection.training import (
    DetectionHistory,
    MapData,
    detection_loss,
    detection_metrics,
    focal_loss,
    predict,
    train_detection,
)

__all__ = [
    "BOX_WEIGHTS",
    "FORMAT_VERSION",
    "KIND",
    "LEVELS",
    "MAPS_VERSION",
    "ControlConfig",
    "Detection",
    "DetectionConfig",
    "DetectionController",
    "DetectionHistory",
    "Detector",
    "MapData",
    "Subnet",
    "box_iou",
    "decode_boxes",
    "detection_loss",
    "detection_metrics",
    "encode_boxes",
    "focal_loss",
    "label_boxes",
    "load_detection",
    "make_anchors",
    "model_payload",
    "predict",
    "train_detection",
    "turn_rate_of_box",
]
