"""Ingest's sources on real files: a recording written by ``write_recording`` /
``write_random_sequence`` and read back with the real ``read_recording``."""

from __future__ import annotations

import numpy as np
from wastedepth.services.sources import RecordingSource


def test_recording_source_replays_a_written_recording(tmp_path):
    from wastedepth.simulate import SimRig, Simulator, load_scenario, write_recording

    sim = Simulator(load_scenario("paper_exp1"), SimRig.default())
    folder = write_recording(tmp_path / "rec", sim, 3)
    src = RecordingSource(folder)
    assert (src.camera_fps, src.lidar_hz) == (15.0, 10.0)
    assert src.lidar_model == sim.rig.lidar
    np.testing.assert_allclose(src.calibration.camera.K, sim.rig.calib.camera.K)
    cap, again = src.capture(1), src.capture(4)  # loops over the 3 frames
    f1 = sim.frame(1)
    np.testing.assert_array_equal(cap.rgb, f1.rgb)
    np.testing.assert_array_equal(cap.depth_raw, f1.depth_raw)
    assert cap.depth_scale_m == f1.depth_scale and again is not cap
    np.testing.assert_array_equal(again.depth_raw, cap.depth_raw)
    assert [t.id for t in cap.truth] == [t.id for t in f1.truth]
    assert [t.depth_m for t in cap.truth] == [t.depth_m for t in f1.truth]
    # Scan j: the one recorded with the frame current at j / 10 Hz (frame round(1.5 j) mod 3).
    np.testing.assert_array_equal(src.scan(2).xyz, sim.frame(0).scan.xyz)  # round(3) % 3 = 0
    np.testing.assert_array_equal(src.scan(1).xyz, sim.frame(2).scan.xyz)  # round(1.5) = 2


def test_random_sequence_changes_ground_truth_every_frame(tmp_path):
    from wastedepth.simulate import read_recording, write_random_sequence

    folder = write_random_sequence(tmp_path / "seq", 3, seed=4)
    src = RecordingSource(folder)
    truths = [src.capture(i).truth for i in range(3)]
    assert all(truths)
    depths = [tuple(round(t.depth_m, 3) for t in tr) for tr in truths]
    assert len(set(depths)) == 3  # distinct objects and depths in each frame
    rec = read_recording(folder)
    assert [e["scene"] for e in rec.entries] == [f"{k:06d}.scene.json" for k in range(3)]
    assert [src.capture(3 + i).truth[0].depth_m for i in range(3)] == [
        tr[0].depth_m for tr in truths
    ]
