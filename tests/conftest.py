"""Shared fixtures: where the real test data lives, and skips with a reason when it is absent."""

from __future__ import annotations

import os
from pathlib import Path

import pytest

# One OpenBLAS thread in the test processes and in every process they start (the environment is
# inherited), set before numpy is first imported: with two workers and their services on 2 cores,
# OpenBLAS's idle threads spin for nothing (the numerical in-process tests took 24 % more CPU,
# 19.2 vs 14.4 s user for test_simulate, _pipeline, _bundled_model, _densify and _sources).
os.environ.setdefault("OPENBLAS_NUM_THREADS", "1")
# Bytecode caching on for the processes the tests start: with PYTHONDONTWRITEBYTECODE set (as
# on this project's development machine) every service start compiled each wastedepth module it
# imports from source again (0.06 s of CPU of its 0.45 s import, ~150 process starts a run).
os.environ.pop("PYTHONDONTWRITEBYTECODE", None)

REPO = Path(__file__).resolve().parents[1]
# The project's real data lies beside the checkout (../shared/data), on CI too.
SHARED_DATA = Path(os.environ.get("WASTEDEPTH_SHARED_DATA", REPO.parent / "shared" / "data"))


@pytest.fixture(scope="session")
def shared_data() -> Path:
    if not SHARED_DATA.is_dir():
        pytest.skip(f"shared test data not found at {SHARED_DATA} (set WASTEDEPTH_SHARED_DATA)")
    return SHARED_DATA


# Tests that are marked slow here rather than where they are written: each duplicates what a
# faster default-run test checks (another attack of the same kind, another bag format through
# the same services, another real-process path of one feature), or stresses the machine, and
# each takes 6-45 s on 2 cores (measured 2026-12-14). `pytest -m slow` runs them.
SLOW = {
    "test_eval.py::test_eval_quick_end_to_end",
    "test_up.py::test_a_killed_service_is_restarted_and_objects_flow_again",
    "test_up.py::test_up_secure_runs_over_mutual_tls_and_a_client_certificate_queries_it",
    "test_overload.py::test_a_short_overload_is_absorbed",
    "test_untrusted.py::test_image_bombs_are_refused_before_decoding",
    "test_untrusted.py::test_a_forged_second_queryable_is_warned_about",
    "test_untrusted.py::test_a_calibration_flood_changes_nothing",
    "test_untrusted.py::test_a_detection_flood_under_the_real_id_does_not_cut_objects",
    "test_untrusted.py::test_clients_tell_an_unreachable_router_from_a_missing_fusion",
    "test_untrusted.py::test_clients_end_quietly_when_their_reader_goes",
    "test_bag_e2e.py::test_kitti_ros1_bag_through_the_services_equals_fuse",
    "test_bag_e2e.py::test_litter_frame_mcap_bag_through_serve_ingest_equals_fuse",
    "test_bag_e2e.py::test_bad_bags_stop_serve_ingest_and_up_with_one_line_and_exit_2",
    "test_late_detections.py::test_late_detections_match_ground_truth_of_their_own_frame",
    "test_late_scans.py::test_late_scan_still_gives_a_lidar_backed_result_for_its_frame",
    "test_services_e2e.py::test_streams_that_stop_are_flagged_and_fusion_goes_on",
    "test_fleet.py::test_onboard_fallback_takes_over_when_the_remote_detector_dies_and_hands_back",
    "test_two_hosts.py",
    "test_detector_swap.py",
    "test_listeners.py",
    "test_certs.py::test_cli_init_issue_and_config",
    "test_malformed.py",
    "test_large_payloads.py",
    "test_bag_velodyne.py::test_ingest_publishes_the_nebula_scans_as_the_reference_decodes_them",
    "test_cli_detect.py::test_the_bundled_model_by_name_works_from_any_folder",
}


# The files that take longest (5-25 s each on 2 cores, most of it waiting on their services),
# longest first: they run first, so that the two workers (pytest-xdist, whole files each) end
# with short files and together. The other files keep their order after them.
LONG_FIRST = (
    "test_record.py",
    "test_untrusted.py",
    "test_fuzz.py",
    "test_fusion_queries.py",
    "test_up.py",
    "test_bag_e2e.py",
    "test_services_e2e.py",
    "test_late_detections.py",
    "test_late_scans.py",
    "test_tls.py",
    "test_fleet.py",
    "test_transport.py",
)


def pytest_collection_modifyitems(config, items):
    for item in items:
        file = item.path.name
        name = item.originalname if hasattr(item, "originalname") else item.name
        if file in SLOW or f"{file}::{name}" in SLOW:
            item.add_marker(pytest.mark.slow)
    rank = {f: i for i, f in enumerate(LONG_FIRST)}
    items.sort(key=lambda item: rank.get(item.path.name, len(LONG_FIRST)))  # stable
