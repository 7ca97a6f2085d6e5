"""The detector's fast pre-processing and NMS against straightforward references, on real images.

``prepare`` converts the resized image straight into its window of the input tensor and fills
only the letterbox's borders; ``decode.nms`` works in blocks of sorted boxes. Both must give
what the plain way gives, bit for bit: a padded uint8 canvas converted as a whole, and greedy NMS
with one IoU pass per kept box. Checked on the litter photos (640 x 640: padded left and right
for the bundled 512 x 384 model), the TUM frame (640 x 480: no padding) and odd-sized crops
(padding on one side), through the bundled model, YOLOX-nano (top-left letterbox, BGR, 0-255)
and NanoDet-m (plain resize, mean / std), down to a confidence of 0.001 (thousands of
candidates: many NMS blocks).
"""

from __future__ import annotations

from pathlib import Path

import cv2
import numpy as np
import pytest
from hypothesis import given, settings
from hypothesis import strategies as st

from wastedepth.detect import Detector, decode, default_model_path
from wastedepth.detect.preprocess import (
    LETTERBOX_CENTRE,
    LETTERBOX_TOPLEFT,
    RESIZE,
    PreprocessSpec,
    prepare,
)

MODELS = {
    "bundled": None,
    "yolox": ("onnx_yolox_nano", "yolox_nano.onnx"),
    "nanodet": ("onnx_nanodet_m", "nanodet_m_320.onnx"),
}
LITTER_IMAGES = 4  # per split, the first by name


def reference_prepare(rgb: np.ndarray, spec: PreprocessSpec) -> np.ndarray:
    """(3, h, w) float32 the plain way: resize, paste on a padded canvas, convert it all."""
    h0, w0 = rgb.shape[:2]
    ht, wt = spec.size
    if spec.mode == RESIZE:
        canvas = cv2.resize(rgb, (wt, ht), interpolation=cv2.INTER_LINEAR)
    else:
        r = min(ht / h0, wt / w0)
        nw, nh = min(wt, int(round(w0 * r))), min(ht, int(round(h0 * r)))
        left, top = 0, 0
        if spec.mode == LETTERBOX_CENTRE:
            left, top = int(round((wt - nw) / 2 - 0.1)), int(round((ht - nh) / 2 - 0.1))
        img = rgb if (nh, nw) == (h0, w0) else cv2.resize(rgb, (nw, nh))
        canvas = np.full((ht, wt, 3), spec.pad_value, np.uint8)
        canvas[top : top + nh, left : left + nw] = img
    if spec.bgr:
        canvas = canvas[..., ::-1]
    gain, offset = spec.affine()
    return (canvas.astype(np.float32) * gain + offset).transpose(2, 0, 1)


def reference_nms(xyxy: np.ndarray, score: np.ndarray, iou_threshold: float, max_det=None):
    """Greedy NMS, one vectorised IoU pass over the remaining boxes per kept box."""
    order = np.argsort(-score, kind="stable")
    x1, y1, x2, y2 = (xyxy[:, i].astype(np.float32) for i in range(4))
    area = np.clip(x2 - x1, 0, None) * np.clip(y2 - y1, 0, None)
    keep = []
    while order.size:
        i = order[0]
        keep.append(i)
        if max_det is not None and len(keep) >= max_det:
            break
        rest = order[1:]
        iw = np.clip(np.minimum(x2[i], x2[rest]) - np.maximum(x1[i], x1[rest]), 0, None)
        ih = np.clip(np.minimum(y2[i], y2[rest]) - np.maximum(y1[i], y1[rest]), 0, None)
        inter = iw * ih
        iou = inter / np.maximum(area[i] + area[rest] - inter, 1e-9)
        order = rest[iou <= iou_threshold]
    return np.asarray(keep, np.int64)


def read_rgb(path: Path) -> np.ndarray:
    bgr = cv2.imread(str(path), cv2.IMREAD_COLOR)
    assert bgr is not None, path
    return cv2.cvtColor(bgr, cv2.COLOR_BGR2RGB)


@pytest.fixture(scope="module")
def real_images(shared_data) -> list[np.ndarray]:
    litter = shared_data / "litter_trash_collection"
    paths = [shared_data / "rgbd_open3d_testdata" / "TUM_color.png"]
    for split in ("test", "valid"):
        paths += sorted((litter / split / "images").glob("*.jpg"))[:LITTER_IMAGES]
    images = [read_rgb(p) for p in paths]
    # Crops of odd sizes: a letterbox padded on one side only, and an image smaller than the input.
    tum = images[0]
    return images + [tum[:301, :557].copy(), tum[100:271, 33:390].copy()]


@pytest.fixture(scope="module", params=sorted(MODELS))
def detector(request, shared_data) -> Detector:
    where = MODELS[request.param]
    path = default_model_path() if where is None else shared_data / where[0] / where[1]
    return Detector.load(path, conf_threshold=0.001, intra_op_threads=1)


@pytest.mark.parametrize(
    "spec",
    [
        PreprocessSpec((384, 512)),
        PreprocessSpec((416, 416), LETTERBOX_TOPLEFT, bgr=True, scale=1.0),
        PreprocessSpec(
            (320, 320),
            RESIZE,
            bgr=True,
            scale=1.0,
            mean=(103.5, 116.3, 123.7),
            std=(57.4, 57.1, 58.4),
        ),  # fmt: skip
        PreprocessSpec((64, 96), LETTERBOX_CENTRE, pad_value=0),
    ],
    ids=["ultralytics", "yolox", "nanodet", "small"],
)
def test_prepare_equals_the_padded_canvas_converted(real_images, spec):
    for rgb in real_images:
        want = reference_prepare(rgb, spec)
        got, _ = prepare(rgb, spec)
        assert np.array_equal(got, want), (rgb.shape, spec)
        # ... and so it is written into a slot of a batch tensor that held something else.
        out = np.full((2, 3, *spec.size), np.nan, np.float32)
        prepare(rgb, spec, out=out[1])
        assert np.array_equal(out[1], want) and np.isnan(out[0]).all()


def reference_select(cands: decode.Candidates, agnostic: bool, max_det: int = 100):
    """Candidates kept by class-aware (or agnostic) NMS through :func:`reference_nms`."""
    cls = np.zeros_like(cands.class_id) if agnostic else cands.class_id
    shift = cls.astype(np.float32)[:, None] * (float(np.abs(cands.xyxy).max(initial=0)) + 1.0)
    return cands.take(reference_nms(cands.xyxy + shift, cands.score, 0.45, max_det))


def assert_same(got, want):
    assert np.array_equal(got.xyxy, want.xyxy) and np.array_equal(got.score, want.score)
    assert np.array_equal(got.class_id, want.class_id)


def test_detector_nms_equals_the_plain_loop_on_real_candidates(detector, real_images):
    blocks = []
    for rgb in real_images:
        batch = detector.prepare([rgb])
        outs = detector.infer(batch)
        ((cands, _protos),) = detector.layout.decode_batch(outs, detector.conf_threshold)
        blocks.append(-(-len(cands) // decode.NMS_BLOCK))
        for max_det in (None, 100, 1):
            want = reference_nms(cands.xyxy, cands.score, 0.45, max_det)
            assert np.array_equal(decode.nms(cands.xyxy, cands.score, 0.45, max_det), want)
        for agnostic in (False, True):
            got = decode.select(cands, 0.45, 100, agnostic=agnostic)
            assert_same(got, reference_select(cands, agnostic))
        want = decode.to_detections(
            reference_select(cands, detector.agnostic_nms), batch.transforms[0], detector.names
        )
        assert_same(detector.finish(batch, outs)[0], want)
    assert max(blocks) >= 3, blocks  # the test reached several blocks


def test_detect_equals_the_reference_pipeline(detector, real_images):
    """detect() on each real image = reference pre-processing, the session, reference NMS."""
    detector.conf_threshold = 0.25
    try:
        found = 0
        for rgb in real_images:
            x = reference_prepare(rgb, detector.layout.preprocess)[None]
            ((cands, _),) = detector.layout.decode_batch(detector._model.run(x), 0.25)
            tf = prepare(rgb, detector.layout.preprocess)[1]
            want = decode.to_detections(
                reference_select(cands, detector.agnostic_nms), tf, detector.names
            )
            got = detector.detect(rgb)
            assert_same(got, want)
            found += len(got)
        assert found > len(real_images)  # real boxes compared, not empty lists
    finally:
        detector.conf_threshold = 0.001


@settings(max_examples=60, deadline=None)
@given(
    n=st.integers(0, 400),
    seed=st.integers(0, 2**31 - 1),
    iou=st.sampled_from([0.0, 0.3, 0.45, 0.7, 1.0]),
    max_det=st.sampled_from([None, 1, 7, 100]),
)
def test_nms_equals_the_plain_loop_on_random_boxes(n, seed, iou, max_det):
    """With tied scores, zero-area and identical boxes, which order and ties must not change."""
    rng = np.random.default_rng(seed)
    xy = rng.uniform(0, 200, (n, 2)).astype(np.float32)
    wh = rng.choice([0.0, 1.0, 5.0, 30.0, 80.0], (n, 2)).astype(np.float32)
    xyxy = np.concatenate([xy, xy + wh], 1)
    xyxy[rng.random(n) < 0.2] = xyxy[0] if n else 0  # exact duplicates
    score = rng.choice([0.1, 0.5, 0.5, 0.9], n).astype(np.float32)  # ties
    assert np.array_equal(
        decode.nms(xyxy, score, iou, max_det), reference_nms(xyxy, score, iou, max_det)
    )
