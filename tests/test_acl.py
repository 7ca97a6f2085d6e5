"""The router's access control as a pure function of the identities (no Zenoh here)."""

from __future__ import annotations

from wastedepth.trust.acl import access_control, detector_rules
from wastedepth.trust.certs import Identity


def test_same_identities_in_any_order_give_the_same_config():
    ids = [Identity("robot", "r1"), Identity("client", "a"), Identity("detector", "gpu")]
    assert access_control(ids) == access_control(reversed(ids)) == access_control(ids + ids)


def test_subjects_policies_and_rules_refer_to_each_other():
    ids = [
        Identity("robot", "r1"),
        Identity("robot", "r2"),
        Identity("detector", "gpu"),
        Identity("client", "a"),
        Identity("client", "b"),
    ]
    acl = access_control(ids)
    assert acl["enabled"] is True and acl["default_permission"] == "deny"
    rule_ids = [r["id"] for r in acl["rules"]]
    assert len(rule_ids) == len(set(rule_ids))
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {
        "robot:r1": ["robot:r1"],
        "robot:r2": ["robot:r2"],
        "detector:gpu": ["detector:gpu"],
        "clients": ["client:a", "client:b"],
    }
    for p in acl["policies"]:
        assert set(p["rules"]) <= set(rule_ids) and set(p["subjects"]) <= set(subjects)
    assert all(r["permission"] == "allow" and r["key_exprs"] for r in acl["rules"])


def test_a_detector_publishes_under_its_own_id_only():
    published = [
        r for r in detector_rules("gpu") if r["flows"] == ["ingress"] and "put" in r["messages"]
    ]
    keys = {k for r in published for k in r["key_exprs"]}
    assert keys == {"wastedepth/*/detections/gpu", "wastedepth/*/status/detector-gpu"}


def test_no_clients_no_client_subject():
    acl = access_control([Identity("robot", "r1")])
    assert [s["id"] for s in acl["subjects"]] == ["robot:r1"]
    assert not any(r["id"].startswith("client:") for r in acl["rules"])
    assert access_control([])["rules"] == []


def test_a_recorder_receives_every_robot_and_sends_nothing():
    from wastedepth.trust.acl import recorder_rules

    rules = recorder_rules()
    assert {k for r in rules for k in r["key_exprs"]} == {"wastedepth/*/**"}
    ingress = {m for r in rules if r["flows"] == ["ingress"] for m in r["messages"]}
    assert ingress == {"declare_subscriber"}  # no put, query, token or queryable
    acl = access_control([Identity("recorder", "rec"), Identity("client", "a")])
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {"clients": ["client:a"], "recorders": ["recorder:rec"]}


def _published(rules: list[dict]) -> set[str]:
    return {
        k
        for r in rules
        if r["flows"] == ["ingress"] and "put" in r["messages"]
        for k in r["key_exprs"]
    }


def test_ingest_publishes_its_sensors_only_and_fusion_its_objects_only():
    """Each of a robot's services with its own certificate (issue 24): ingest cannot publish
    objects or detections, fusion cannot publish camera frames, scans or calibration."""
    from wastedepth.trust.acl import fusion_rules, ingest_rules

    assert _published(ingest_rules("r1")) == {
        "wastedepth/r1/camera/frame",
        "wastedepth/r1/camera/rgb",
        "wastedepth/r1/camera/calibration",
        "wastedepth/r1/lidar/scan",
        "wastedepth/r1/sim/truth",
        "wastedepth/r1/status/ingest",
    }
    assert _published(fusion_rules("r1")) == {
        "wastedepth/r1/objects",
        "wastedepth/r1/status/fusion",
    }
    served = lambda rules: {  # noqa: E731
        k for r in rules if "declare_queryable" in r["messages"] for k in r["key_exprs"]
    }
    assert served(ingest_rules("r1")) == {"wastedepth/r1/camera/calibration"}
    assert served(fusion_rules("r1")) == {
        "wastedepth/r1/query/objects",
        "wastedepth/r1/query/map",
        "wastedepth/r1/map/remove",
    }
    acl = access_control([Identity("ingest", "r1"), Identity("fusion", "r1")])
    subjects = {s["id"]: s["cert_common_names"] for s in acl["subjects"]}
    assert subjects == {"ingest:r1": ["ingest:r1"], "fusion:r1": ["fusion:r1"]}


def test_ros2_keys_only_for_the_robots_given_a_domain():
    from wastedepth.trust.acl import ros2_keys

    ids = [Identity("robot", "r1"), Identity("robot", "r2"), Identity("client", "c"),
           Identity("detector", "gpu")]  # fmt: skip
    acl = access_control(ids, {"r1": [0, 7]})
    ros = [r for r in acl["rules"] if any(not k.startswith("wastedepth/") for k in r["key_exprs"])]
    assert {r["id"].split(":")[1] for r in ros} == {"r1"}  # not r2, the client or the detector
    assert {r["id"].split(":")[2] for r in ros} == {"ros2-0", "ros2-7"}
    k = ros2_keys("r1", 7)
    assert "7/**/sensor_msgs::msg::dds_::Image_/*" in k["sensors"]
    assert "7/wastedepth/r1/markers/visualization_msgs::msg::dds_::MarkerArray_/*" in k["outputs"]
    assert k["graph"] == ["@ros2_lv/7/**"]
    assert access_control(ids) == access_control(ids, {})
    # a robot's ingest and fusion, each on its own certificate, get the same domain's keys
    svc = access_control([Identity("robot", "r1"), Identity("ingest", "r1"),
                          Identity("fusion", "r1")], {"r1": 0})  # fmt: skip
    ros = {r["id"].rsplit(":", 1)[0] for r in svc["rules"] if ":ros2-" in r["id"]}
    assert ros == {"robot:r1:ros2-0", "ingest:r1:ros2-0", "fusion:r1:ros2-0"}


def test_ros2_domain_for_a_robot_without_a_certificate_is_an_error():
    import pytest

    from wastedepth.errors import ConfigError

    with pytest.raises(ConfigError, match="r9"):
        access_control([Identity("robot", "r1")], {"r9": 0})
