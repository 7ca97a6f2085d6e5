"""The simulator: exact ground truth, the noise laws, determinism, LiDAR geometry, scenarios."""

from __future__ import annotations

from dataclasses import replace

import numpy as np
import pytest

from wastedepth.simulate import (
    CLASSES,
    SCENARIO_NAMES,
    Scene,
    SceneObject,
    SimRig,
    Simulator,
    load_scenario,
    random_scene,
)
from wastedepth.simulate.scene import CameraPose, Lighting
from wastedepth.types import FusedDepth


@pytest.fixture(scope="module")
def exp1() -> Simulator:
    return Simulator(load_scenario("paper_exp1"), SimRig.default())


def plates_scene(depths, seed=7) -> Scene:
    """Tall thin cartons facing a level camera: every visible pixel has the same camera Z."""
    xs = (-0.25, 0.5, 1.5, 0.0)  # side by side in the image, none hiding another
    objs = tuple(
        SceneObject("carton", x_m=x, z_m=z + 0.0005, size_m=(0.4, 0.001, 1.3))
        for x, z in zip(xs, depths, strict=False)
    )
    return Scene(
        name="plates",
        seed=seed,
        camera=CameraPose(height_m=0.65, pitch_deg=0.0),
        lighting=Lighting(shadows=False),
        objects=objs,
    )


def test_frame_layout(exp1):
    f = exp1.frame(0)
    assert f.rgb.shape == (480, 640, 3) and f.rgb.dtype == np.uint8
    assert f.depth_raw.shape == (480, 640) and f.depth_raw.dtype == np.uint16
    assert f.depth_true_m.dtype == np.float32 and f.depth_scale == 0.001
    assert f.calib.camera.size == (640, 480)
    assert (
        f.scan.ring.dtype == np.uint16
        and f.scan.time_s is not None
        and f.scan.intensity is not None
    )
    assert len(f.truth) == 8
    for t in f.truth:
        assert CLASSES[t.class_id] == t.class_name
        x1, y1, x2, y2 = t.xyxy.astype(int)
        rows, cols = np.nonzero(t.mask)
        assert (x1, y1, x2, y2) == (cols.min(), rows.min(), cols.max() + 1, rows.max() + 1)
        assert t.n_pixels == int(t.mask.sum()) and 0 < t.visible_fraction <= 1
        assert abs(t.center_cam[2] - t.depth_m) < 0.1
    masks = np.stack([t.mask for t in f.truth])
    assert masks.sum(0).max() == 1  # each pixel belongs to one object at most


def test_median_of_truth_mask_is_exact_and_others_bounded(exp1):
    from wastedepth.estimate import estimate_methods

    f = exp1.frame(0)
    masks = np.stack([t.mask for t in f.truth])
    boxes = np.stack([t.xyxy for t in f.truth])
    res = estimate_methods(
        FusedDepth(f.depth_true_m),
        boxes,
        f.calib.camera,
        masks=masks,
        methods=("average", "median", "nearest"),
    )
    gt = np.array([t.depth_m for t in f.truth])
    for t in f.truth:
        assert np.median(f.depth_true_m[t.mask].astype(np.float64)) == t.depth_m
    assert np.abs(res["median"].depth_m - gt).max() < 1e-6
    assert np.all(res["nearest"].depth_m <= gt + 1e-6)
    # A bottle or carton is at most ~0.25 m deep: the mean stays within its extent.
    assert np.abs(res["average"].depth_m - gt).max() < 0.1


def test_fronto_parallel_plates_every_paper_method_within_1mm():
    from wastedepth.estimate import estimate_methods

    depths = [1.0, 2.0, 3.5, 5.5]
    sim = Simulator(plates_scene(depths), SimRig.default())
    f = sim.frame(0)
    assert [round(t.depth_m, 6) for t in f.truth] == depths
    masks = np.stack([t.mask for t in f.truth])
    boxes = np.stack([t.xyxy for t in f.truth])
    fused = FusedDepth(f.depth_true_m)
    for kw in ({"masks": masks}, {"shrink": 0.4}):
        res = estimate_methods(
            fused, boxes, f.calib.camera, methods=("average", "median", "nearest", "centre"), **kw
        )
        for m, r in res.items():
            assert np.abs(r.depth_m - depths).max() < 1e-3, (m, kw, r.depth_m)


def test_depth_noise_follows_c_z_squared():
    depths = [1.0, 4.0]
    sim = Simulator(plates_scene(depths, seed=11), SimRig.default())
    c = sim.rig.depth_camera.noise_coeff
    errs = {z: [] for z in depths}
    for i in range(3):
        f = sim.frame(i)
        for t, z in zip(f.truth, depths, strict=True):
            inner = t.mask & (f.depth_raw > 0)
            errs[z].append(f.depth_raw[inner] * f.depth_scale - f.depth_true_m[inner])
    for z in depths:
        e = np.concatenate(errs[z])
        assert len(e) > 2000
        sigma = c * z * z
        want = np.sqrt(sigma**2 + f.depth_scale**2 / 12)  # plus the 1 mm quantisation
        assert abs(e.std() / want - 1) < 0.1, (z, e.std(), want)
        assert abs(e.mean()) < 4 * want / np.sqrt(len(e)) + 1e-4


def test_depth_ranges_and_invalid_pixels(exp1):
    f = exp1.frame(1)
    d = f.depth_m
    valid = d > 0
    dm = exp1.rig.depth_camera
    assert d[valid].min() >= dm.min_depth_m - 0.01 and d[valid].max() <= dm.max_depth_m + 0.01
    assert not valid[f.depth_true_m == 0].any()  # sky never has depth
    frac = 1 - valid[(f.depth_true_m > 0.5) & (f.depth_true_m < 8)].mean()
    assert 0.01 < frac < 0.2


def test_determinism_and_seeds(exp1):
    again = Simulator(load_scenario("paper_exp1"), SimRig.default())
    a5, a2 = again.frame(5), again.frame(2)  # order does not matter
    for a, b in ((a2, exp1.frame(2)), (a5, exp1.frame(5))):
        assert a.rgb.tobytes() == b.rgb.tobytes()
        assert a.depth_raw.tobytes() == b.depth_raw.tobytes()
        assert a.scan.xyz.tobytes() == b.scan.xyz.tobytes()
        assert a.stamp_ns == b.stamp_ns
    assert exp1.frame(2).depth_raw.tobytes() != exp1.frame(3).depth_raw.tobytes()
    other = Simulator(replace(load_scenario("paper_exp1"), seed=999), SimRig.default())
    assert other.frame(2).rgb.tobytes() != a2.rgb.tobytes()


def test_stamps_follow_rates(exp1):
    f0, f1, f3 = exp1.frame(0), exp1.frame(1), exp1.frame(3)
    assert f1.stamp_ns - f0.stamp_ns == round(1e9 / 15)
    assert (
        f3.stamp_ns - f0.stamp_ns == 200_000_000
        and f3.scan.stamp_ns == f0.scan.stamp_ns + 200_000_000
    )
    assert f1.scan.stamp_ns == f0.scan.stamp_ns  # 66.7 ms: still the scan that started at 0
    assert exp1.scan(1).stamp_ns - exp1.scan(0).stamp_ns == 100_000_000


def test_lidar_geometry_on_empty_ground():
    lidar = replace(SimRig.default().lidar, range_noise_m=0.0)
    rig = SimRig.default(lidar=lidar, lidar_dropout=0.0)
    scene = Scene(name="empty", seed=1)
    sim = Simulator(scene, rig)
    scan = sim.scan(0)
    lm = rig.lidar
    down = [r for r, e in enumerate(lm.elevations_deg) if e < 0]
    assert len(scan) == len(down) * lm.n_azimuth == 8 * 1800  # every upward beam misses (sky)
    assert set(np.unique(scan.ring).tolist()) == set(down)
    el = np.degrees(np.arctan2(scan.xyz[:, 2], np.hypot(scan.xyz[:, 0], scan.xyz[:, 1])))
    assert np.abs(el - np.asarray(lm.elevations_deg)[scan.ring]).max() < 1e-3
    # Every point lies on the ground plane (level frame y = camera height).
    p_level = scan.xyz.astype(np.float64) @ sim.T_level_lidar[:3, :3].T + sim.T_level_lidar[:3, 3]
    assert np.abs(p_level[:, 1] - scene.camera.height_m).max() < 1e-4
    assert (scan.xyz[:, 0] < 0).sum() > 1000  # points behind the camera exist
    assert scan.time_s.min() >= 0 and scan.time_s.max() < 1 / lm.rate_hz


def test_lidar_default_scan(exp1):
    s = exp1.scan(0)
    lm = exp1.rig.lidar
    assert lm.n_rings * lm.n_azimuth == 28_800
    assert 10_000 < len(s) < 28_800
    r = np.linalg.norm(s.xyz, axis=1)
    assert r.min() >= lm.min_range_m and 0 <= s.intensity.min() and s.intensity.max() <= 255
    # The camera-side ground return lies 0.95 m under the LiDAR, give or take the range noise.
    T = exp1.T_level_lidar
    y = s.xyz.astype(np.float64) @ T[:3, :3].T + T[:3, 3]
    ahead = (s.xyz[:, 0] > 2) & (np.abs(s.xyz[:, 1]) < 0.3) & (r < 5)
    assert np.median(np.abs(y[ahead, 1] - 0.65)) < 0.05


def test_shipped_scenarios():
    counts = {"paper_exp1": 8, "paper_exp2": 6, "paper_exp3": 9}
    for name in SCENARIO_NAMES:
        s = load_scenario(name)
        assert s.name == name and len(s.objects) >= 1
        if name in counts:
            assert len(s.objects) == counts[name]
            assert all(1.7 <= o.z_m <= 6.05 for o in s.objects)


def test_random_scene_is_seeded_and_balanced():
    assert random_scene(5) == random_scene(5)
    assert random_scene(5) != random_scene(6)
    s = random_scene(12, n_objects=12)
    assert len(s.objects) >= 10
    counts = np.bincount([o.class_id for o in s.objects], minlength=4)
    assert counts.max() - counts.min() <= 2
    for seed in range(20):
        n = len(random_scene(seed).objects)
        assert 0 <= n <= 12


def test_random_scene_renders_visible_objects():
    sim = Simulator(random_scene(3, n_objects=8), SimRig.default())
    f = sim.frame(0)
    assert len(f.truth) >= 5
    assert all(0.3 <= t.depth_m <= 6.5 for t in f.truth)
