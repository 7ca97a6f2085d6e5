"""Training on real labelled images: the YOLOX-Nano start read from its ONNX export, a few steps
on real litter photos, `wastedepth train` on a YOLO folder and a COCO json, the exported model
loaded by the runtime with its names, and an exported model read back as a training start.

Needs the ``[train]`` extra (torch, pycocotools); CI installs torch in a step of its own and
runs this file there (``.ci/run``)."""

from __future__ import annotations

import json

import numpy as np
import pytest
from harness import YOLOX, cli
from test_datasets import coco_json, small_yolo_set

torch = pytest.importorskip("torch", reason="training tests need torch (pip install -e '.[train]')")
pytest.importorskip("onnx")
pytest.importorskip("pycocotools")

from wastedepth.datasets import load_labelled  # noqa: E402
from wastedepth.detect import Detector  # noqa: E402
from wastedepth.train.finetune import (  # noqa: E402
    FinetuneConfig,
    RealSamples,
    collate,
    load_init,
    real_sample,
)
from wastedepth.train.loss import DetectionLoss  # noqa: E402
from wastedepth.train.model import flatten, make_anchors  # noqa: E402
from wastedepth.train.yolox import (  # noqa: E402
    YOLOXNano,
    check_against_onnx,
    from_onnx,
    load_onnx_weights,
)

WASTE = ("plastic", "carton", "glass", "metal")
MAP = "bottle=plastic,cups=carton,drink-cans=metal,drink-packets=carton,styrofoam=plastic"


@pytest.fixture(autouse=True)
def _threads():
    torch.manual_seed(0)
    torch.set_num_threads(2)


@pytest.fixture
def yolox(shared_data):
    if not YOLOX.is_file():
        pytest.skip(f"{YOLOX} not found")
    return YOLOX


def test_yolox_nano_from_its_onnx_export_computes_what_onnxruntime_does(yolox):
    m = YOLOXNano(80, objectness=True)
    load_onnx_weights(m, yolox)
    assert check_against_onnx(m, yolox) < 1e-3


def test_a_few_steps_on_real_photos_lower_the_loss(yolox, shared_data, tmp_path):
    data = load_labelled(small_yolo_set(shared_data, tmp_path, n_train=4, n_val=0))
    cfg = FinetuneConfig(out=str(tmp_path), names=WASTE, class_map=MAP, imgsz=(128, 128),
                         mosaic=0.0)  # fmt: skip
    from wastedepth.detect.classmap import ClassMap

    real = RealSamples(data.split("train"), data.names, list(WASTE), ClassMap.parse(MAP))
    rng = np.random.default_rng(0)
    x, gb, gl, gv = collate([real_sample(real, rng, cfg) for _ in range(4)])
    model, _ = load_init(str(yolox), WASTE)
    opt = torch.optim.AdamW(model.parameters(), lr=1e-3)
    crit = DetectionLoss()
    points, stride = make_anchors([(128 // s, 128 // s) for s in model.strides], model.strides)
    losses = []
    for _ in range(12):
        cls, raw, _ = flatten(model(x))
        loss, _ = crit(cls, model.decode(raw, points, stride), points, stride, gb, gl, gv)
        opt.zero_grad()
        loss.backward()
        opt.step()
        losses.append(float(loss))
    assert losses[-1] < 0.7 * losses[0], losses


def _train(data, tmp_path, *extra):
    out = tmp_path / "run"
    r = cli("train", "--data", str(data), "--init", str(YOLOX), "--class-map", MAP,
            "--names", ",".join(WASTE), "--imgsz", "128", "160", "--batch", "2", "--epochs", "1",
            "--threads", "2", "--out", str(out), *extra)  # fmt: skip
    assert r.returncode == 0, r.stderr
    return out


def test_train_on_a_yolo_folder_exports_a_model_the_runtime_loads_with_its_names(
    yolox, shared_data, tmp_path
):
    out = _train(small_yolo_set(shared_data, tmp_path / "data"), tmp_path)
    assert (out / "last.pt").is_file() and (out / "best.pt").is_file()
    recs = [json.loads(line) for line in (out / "log.jsonl").read_text().splitlines()]
    assert any("val_AP50" in r for r in recs)
    det = Detector.load(out / "model.onnx")
    assert det.names == WASTE and det.input_size == (128, 160)
    assert det.family == "yolov8"
    # the exported model is its own checkpoint: read back, it computes what the file does
    model, names, _ = from_onnx(out / "model.onnx")
    assert names == WASTE
    img = load_labelled(tmp_path / "data" / "data.yaml").split("val")[0].read_rgb()
    ours = det.detect(img)
    again_path = tmp_path / "again.onnx"
    from wastedepth.train.export import export_onnx

    export_onnx(model, WASTE, again_path, (128, 160), extra_meta={"arch": "wastedetx"},
                score_power=float(Detector.load(out / "model.onnx")._model.metadata
                                  ["score_power"]))  # fmt: skip
    again = Detector.load(again_path).detect(img)
    np.testing.assert_allclose(ours.xyxy, again.xyxy, atol=1e-2)
    np.testing.assert_allclose(ours.score, again.score, atol=1e-4)


def test_train_on_a_coco_json(yolox, shared_data, tmp_path):
    yolo = load_labelled(small_yolo_set(shared_data, tmp_path / "data", n_train=3, n_val=0))
    items = yolo.split("train")
    coco = coco_json(items, first_category=0)
    (tmp_path / "train.json").write_text(json.dumps(coco))
    out = _train(tmp_path / "train.json", tmp_path)
    assert Detector.load(out / "model.onnx").names == WASTE


def test_a_class_map_typo_is_one_line_and_exit_2(yolox, shared_data, tmp_path):
    data = small_yolo_set(shared_data, tmp_path)
    r = cli("train", "--data", str(data), "--init", str(yolox), "--class-map", "botle=plastic")
    assert r.returncode == 2 and "the data set has no class 'botle'" in r.stderr, r.stderr
    r = cli("train", "--data", str(data), "--init", str(yolox), "--class-map", "bottle=plastik",
            "--names", ",".join(WASTE))  # fmt: skip
    assert r.returncode == 2 and "'plastik' is not one of the model's classes" in r.stderr


def test_a_stopped_run_resumes_where_it_stopped(yolox, shared_data, tmp_path):
    data = small_yolo_set(shared_data, tmp_path / "data", n_train=3, n_val=1)
    out = _train(data, tmp_path)
    first = [json.loads(s) for s in (out / "log.jsonl").read_text().splitlines()]
    ck = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    assert ck["state"]["epoch"] == 1
    steps = ck["state"]["step"]
    r = cli("train", "--data", str(data), "--resume", str(out / "last.pt"), "--init", str(yolox),
            "--names", ",".join(WASTE), "--imgsz", "128", "160", "--batch", "2", "--epochs", "2",
            "--out", str(out))  # fmt: skip
    assert r.returncode == 0, r.stderr
    ck2 = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    assert ck2["state"]["epoch"] == 2 and ck2["state"]["step"] == 2 * steps
    # the first epoch's record carried over (as JSON: a NaN metric equals itself there)
    assert json.dumps(ck2["state"]["history"][0], sort_keys=True) == json.dumps(
        first[-1], sort_keys=True
    )


@pytest.mark.parametrize("flag", ["--init", "--resume"])
def test_a_file_that_is_no_checkpoint_is_one_line_and_exit_2(shared_data, tmp_path, flag):
    junk = tmp_path / "x.pt"
    junk.write_bytes(b"not a checkpoint " * 64)
    r = cli("train", "--data", str(small_yolo_set(shared_data, tmp_path / "d")), flag, str(junk))
    assert r.returncode == 2 and r.stderr.count("\n") == 1, r.stderr
    assert f"{flag} {junk}: not a checkpoint of wastedepth train" in r.stderr


def test_activation_relu_trains_exports_and_reads_back_as_relu(yolox, shared_data, tmp_path):
    import onnx

    from wastedepth.train.export import export_onnx
    from wastedepth.train.yolox import activation_of

    data = small_yolo_set(shared_data, tmp_path / "data", n_train=3, n_val=1)
    out = _train(data, tmp_path, "--activation", "relu")
    ck = torch.load(out / "last.pt", map_location="cpu", weights_only=False)
    assert ck["activation"] == "relu"
    graph = onnx.load(str(out / "model.onnx"))
    ops = [n.op_type for n in graph.graph.node]
    meta = {p.key: p.value for p in graph.metadata_props}
    assert meta["activation"] == "relu"
    # SiLU exports as Sigmoid + Mul after every convolution; ReLU leaves only the head's sigmoids
    assert ops.count("Relu") >= 60 and ops.count("Sigmoid") <= 3, (
        ops.count("Relu"),
        ops.count("Sigmoid"),
    )
    model, names, _ = from_onnx(out / "model.onnx")
    assert activation_of(model) == "relu" and names == WASTE
    img = load_labelled(data).split("val")[0].read_rgb()
    det = Detector.load(out / "model.onnx", conf_threshold=0.001)
    again = tmp_path / "again.onnx"
    export_onnx(model, WASTE, again, (128, 160), extra_meta={"arch": "wastedetx"},
                score_power=float(det._model.metadata["score_power"]))  # fmt: skip
    a, b = det.detect(img), Detector.load(again, conf_threshold=0.001).detect(img)
    assert len(a.score) == len(b.score) > 0
    np.testing.assert_allclose(a.score, b.score, atol=1e-4)
    # a start trained with SiLU is read back as SiLU (the bundled model's checkpoints say silu)
    silu, _ = load_init(str(yolox), WASTE)
    assert activation_of(silu) == "silu"
    relu, _ = load_init(str(out / "last.pt"), WASTE)
    assert activation_of(relu) == "relu"
