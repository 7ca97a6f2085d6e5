"""Zenoh access control for wastedepth's roles, as data: the router's ``access_control`` section.

:func:`access_control` maps identities (role + name, from the certificates, see
:mod:`wastedepth.trust.certs`) to the rules Zenoh's router enforces on each TLS link, by certificate
common name (``cert_common_names``). Everything not allowed is denied (``default_permission:
deny``), a link without a certificate included. The router sees two flows per link: *ingress*,
what the node sends (its publications, declarations, queries, replies) and *egress*, what the
router forwards to it. Per role:

- **ingest** ``R`` (``wastedepth up --secure`` gives each of a robot's services its own
  certificate): publishes ``R``'s camera frames and RGB, LiDAR scans, calibration and simulator
  truth, and its status and liveliness token as instance ``ingest``; serves
  ``camera/calibration``; receives ``R``'s objects and calibration (the DDS bridge, which runs
  in ingest's place, hands the objects back to ROS 2). It cannot publish objects or detections.
- **fusion** ``R``: receives ``R``'s frames, scans, calibration and every detector's
  detections for ``R``; publishes ``R``'s objects, and its status and liveliness token as
  instance ``fusion``; serves ``query/objects``, ``query/map`` and ``map/remove``; asks
  ``camera/calibration``. It cannot publish camera frames, scans, calibration or detections.
- **robot** ``R`` (one certificate for all of a robot's services, where they share one trust
  domain, and the robot's picker): what ingest and fusion may do together, under any instance
  name, and only it may ask its own ``map/remove`` (its picker).
- **detector** ``D``: receives ``camera/rgb`` of any robot; publishes only
  ``wastedepth/*/detections/D`` (its own detector id), and its status and liveliness token as
  instance ``detector-D`` (the detector service's default instance name).
- **client**: queries ``query/objects`` and ``query/map`` and receives objects, statuses and
  liveliness (what ``wastedepth query`` and ``wastedepth status`` need) of any robot; publishes
  nothing.
- **router**: no rules; its certificate is the one that serves TLS (:mod:`wastedepth.trust.certs`)
and
  its own session is inside the router, on no link.
- **recorder** (``wastedepth record``): receives every message of any robot (what it records:
  frames, RGB, scans, calibration, detections, objects, statuses, truth); publishes, queries and
  declares nothing else.
- **a ROS 2 robot on rmw_zenoh** (``--ros2``, ``--ros2-out``; :func:`ros2_rules`, added to robot
  ``R``'s when it has a ROS domain): the robot's certificate, held by its ``rmw_zenohd`` (router
  to router) or its nodes, may publish the sensor types ingest reads (Image, CompressedImage,
  CameraInfo, PointCloud2, VelodyneScan, TFMessage, Odometry, on any topic of the domain) and
  announce their publishers' and nodes' liveliness tokens; ingest may subscribe to them, read the
  domain's ``@ros2_lv`` tokens and query the transient-local caches (``/tf_static``, CameraInfo);
  fusion may publish ``/wastedepth/R/{detections_3d,detections_2d,markers}`` and announce its node
  and their publishers; the robot's nodes may subscribe to those. No other role has any ROS key:
  a client's or detector's publication on a sensor topic is dropped at the router. ROS topics
  carry no robot name: robots sharing a ROS domain share its sensor keys (give each its own).

Every node is a Zenoh *client* of the router (:mod:`wastedepth.trust.secure`), so all its traffic
crosses the router and meets these rules. A declared publisher sends only when it knows of a
matching subscriber, so the subscriptions that concern what a node may publish are forwarded
to it (``declare_subscriber`` egress: ``interest`` rules; without them a detector's detections
stop, measured); they are the only declarations a node is sent. A rule allows a message when
its key expression includes the message's (Zenoh's ``nodes_including``), so wildcard
subscriptions and queries (fusion's ``wastedepth/R/detections/*``, a client's
``wastedepth/*/objects``, its query on ``wastedepth/*/query/objects`` as it reaches a robot)
need wildcard rules.
"""

from __future__ import annotations

from collections.abc import Iterable, Mapping

from wastedepth.errors import ConfigError
from wastedepth.schemas import keys
from wastedepth.trust.certs import Identity

ANY = keys.ANY
IN, OUT = "ingress", "egress"


def detector_instance(detector_id: str) -> str:
    """The status/liveliness instance name of a detector (the detector service's default)."""
    return f"detector-{detector_id}"


def _rule(rule_id: str, messages: list[str], flow: str, key_exprs: list[str]) -> dict:
    return {
        "id": rule_id,
        "messages": messages,
        "flows": [flow],
        "permission": "allow",
        "key_exprs": sorted(set(key_exprs)),
    }


def robot_rules(robot: str) -> list[dict]:
    """What robot ``robot``'s services (ingest, fusion) may send and receive."""
    r = robot
    published = [
        keys.camera_frame(r),
        keys.camera_rgb(r),
        keys.camera_calibration(r),
        keys.lidar_scan(r),
        keys.objects(r),
        keys.status(r, ANY),
        keys.sim_truth(r),
    ]
    received = [
        keys.camera_frame(r),
        keys.camera_calibration(r),
        keys.lidar_scan(r),
        keys.detections(r, ANY),
    ]
    served = [
        keys.query_objects(r),
        keys.query_map(r),
        keys.map_remove(r),
        keys.camera_calibration(r),
    ]
    # whoever subscribes to what it publishes, on any robot chunk (see the module docstring)
    interest = [k.replace(f"{keys.ROOT}/{r}/", f"{keys.ROOT}/{ANY}/", 1) for k in published]
    # ... and a recorder's one subscription to everything: it only tells the robot that someone
    # listens; what reaches the recorder is still its own receive rule's to decide
    interest.append(keys.everything(ANY))
    p = f"robot:{r}:"
    return [
        _rule(p + "publish", ["put", "delete"], IN, published),
        _rule(p + "announce", ["liveliness_token"], IN, [keys.alive(r, ANY)]),
        _rule(p + "subscribe", ["declare_subscriber"], IN, received),
        _rule(p + "receive", ["put", "delete"], OUT, received),
        _rule(p + "serve", ["declare_queryable", "reply"], IN, served),
        _rule(
            p + "queried",
            ["query"],
            OUT,
            [
                keys.query_objects(ANY),
                keys.query_map(ANY),
                keys.map_remove(r),
                keys.camera_calibration(r),
            ],
        ),
        # The robot's own picker (its certificate) removes what it picked up: no other role.
        _rule(p + "ask", ["query"], IN, [keys.camera_calibration(r), keys.map_remove(r)]),
        _rule(p + "answered", ["reply"], OUT, [keys.camera_calibration(r), keys.map_remove(r)]),
        _rule(p + "interest", ["declare_subscriber"], OUT, interest),
    ]


def _interest(published: list[str]) -> list[str]:
    """The subscriptions a node that publishes ``published`` is told of: those on any robot's
    keys of the same kinds (a client's ``wastedepth/*/status/*``, ``up``'s watch), and a
    recorder's one subscription to everything (it only tells the node that someone listens;
    what reaches the recorder is still its own receive rule's to decide)."""
    out = [k.replace(f"{keys.ROOT}/", "", 1).split("/", 1)[1] for k in published]
    return [f"{keys.ROOT}/{ANY}/{k}" for k in out] + [
        keys.status(ANY, ANY),
        keys.everything(ANY),
    ]


#: the status/liveliness instance of each of a robot's services (their default ``--instance``)
SERVICE_INSTANCE = {"ingest": "ingest", "fusion": "fusion"}


def ingest_rules(robot: str) -> list[dict]:
    """What robot ``robot``'s ingest may send and receive: its sensors out, nothing of others."""
    r, inst = robot, SERVICE_INSTANCE["ingest"]
    published = [
        keys.camera_frame(r),
        keys.camera_rgb(r),
        keys.camera_calibration(r),
        keys.lidar_scan(r),
        keys.sim_truth(r),
        keys.status(r, inst),
    ]
    received = [keys.objects(r), keys.camera_calibration(r)]  # the DDS bridge's way back
    p = f"ingest:{r}:"
    return [
        _rule(p + "publish", ["put", "delete"], IN, published),
        _rule(p + "announce", ["liveliness_token"], IN, [keys.alive(r, inst)]),
        _rule(p + "subscribe", ["declare_subscriber"], IN, received),
        _rule(p + "receive", ["put", "delete"], OUT, received),
        _rule(p + "serve", ["declare_queryable", "reply"], IN, [keys.camera_calibration(r)]),
        _rule(p + "queried", ["query"], OUT, [keys.camera_calibration(r)]),
        _rule(p + "interest", ["declare_subscriber"], OUT, _interest(published)),
    ]


def fusion_rules(robot: str) -> list[dict]:
    """What robot ``robot``'s fusion (and its query process, on the same certificate) may send
    and receive: the robot's sensors and detections in, its objects and answers out."""
    r, inst = robot, SERVICE_INSTANCE["fusion"]
    published = [keys.objects(r), keys.status(r, inst)]
    received = [
        keys.camera_frame(r),
        keys.camera_calibration(r),
        keys.lidar_scan(r),
        keys.detections(r, ANY),
    ]
    p = f"fusion:{r}:"
    return [
        _rule(p + "publish", ["put", "delete"], IN, published),
        _rule(p + "announce", ["liveliness_token"], IN, [keys.alive(r, inst)]),
        _rule(p + "subscribe", ["declare_subscriber"], IN, received),
        _rule(p + "receive", ["put", "delete"], OUT, received),
        _rule(
            p + "serve",
            ["declare_queryable", "reply"],
            IN,
            [keys.query_objects(r), keys.query_map(r), keys.map_remove(r)],
        ),
        _rule(
            p + "queried",
            ["query"],
            OUT,
            [keys.query_objects(ANY), keys.query_map(ANY), keys.map_remove(r)],
        ),
        _rule(p + "ask", ["query"], IN, [keys.camera_calibration(r)]),
        _rule(p + "answered", ["reply"], OUT, [keys.camera_calibration(r)]),
        _rule(p + "interest", ["declare_subscriber"], OUT, _interest(published)),
    ]


def ros2_keys(robot: str, domain: int) -> dict[str, list[str]]:
    """The rmw_zenoh key expressions of robot ``robot`` on ROS domain ``domain``: ``sensors``
    (the data keys of every sensor type ingest's ``--ros2`` reads, any topic, any type hash),
    ``outputs`` (``--ros2-out``'s three topics), ``history`` (zenoh-ext's ``@adv`` keys of the
    transient-local sensor publishers: their cache queryables and liveliness), ``latched`` (their
    data keys, on which a cache replies to a late subscriber's query), ``tokens`` (the
    liveliness tokens those publishers, fusion's output publishers and any node of the domain
    may declare) and ``graph`` (every token of the domain: what discovery reads)."""
    from wastedepth.ros2 import types as rt
    from wastedepth.ros2 import vision, wire
    from wastedepth.sources.pose import ODOMETRY

    d = int(domain)
    sensor_types = [*rt.SENSOR_TYPES, ODOMETRY]
    latched_types = [rt.CAMERA_INFO, rt.TF_MESSAGE]
    outputs = {vision.out_topic(robot, n): ty for n, ty in vision.OUT_TOPICS.items()}
    lv = f"{wire.ADMIN_SPACE}/{d}/*/*/*"  # admin space, domain, zid, node id, entity id
    tokens = [f"{lv}/{wire.NODE}/**"]
    # ... /MP/<enclave>/<namespace>/<node>/<topic>/<type>/<hash>/<qos>
    tokens += [f"{lv}/{wire.PUBLISHER}/*/*/*/*/{wire.dds_type(ty)}/**" for ty in sensor_types]
    tokens += [f"{lv}/{wire.PUBLISHER}/*/*/*/{wire.mangle(wire.topic_name(t))}/"
               f"{wire.dds_type(ty)}/**" for t, ty in outputs.items()]  # fmt: skip
    return {
        "sensors": [f"{d}/**/{wire.dds_type(ty)}/*" for ty in sensor_types],
        "outputs": [wire.topic_key(d, t, ty, "*") for t, ty in outputs.items()],
        "history": [f"{d}/**/{wire.dds_type(ty)}/*/@adv/**" for ty in latched_types],
        "latched": [f"{d}/**/{wire.dds_type(ty)}/*" for ty in latched_types],
        "tokens": tokens,
        "graph": [f"{wire.ADMIN_SPACE}/{d}/**"],
    }


#: the roles that get a ROS 2 robot's rmw_zenoh rules: the robot's own certificate (its ROS side,
#: and a robot running every service under one certificate), its ingest (``--ros2`` reads the
#: sensor topics and the graph) and its fusion (``--ros2-out`` publishes and announces its topics)
ROS2_ROLES = ("robot", "ingest", "fusion")


def ros2_rules(robot: str, domain: int, role: str = "robot") -> list[dict]:
    """What robot ``robot``'s certificate may do on the rmw_zenoh keys of ROS domain ``domain``
    (the module docstring): its ROS side publishes sensors, ingest reads them, fusion publishes
    its outputs, the ROS side reads those."""
    k = ros2_keys(robot, domain)
    data = k["sensors"] + k["outputs"]
    p = f"{role}:{robot}:ros2-{int(domain)}:"
    return [
        _rule(p + "publish", ["put"], IN, data),
        _rule(p + "receive", ["put"], OUT, data),
        _rule(p + "subscribe", ["declare_subscriber"], IN, data),
        _rule(p + "interest", ["declare_subscriber"], OUT, data),
        _rule(p + "announce", ["liveliness_token"], IN, k["tokens"] + k["history"]),
        _rule(p + "alive", ["liveliness_token"], OUT, k["graph"] + k["history"]),
        _rule(
            p + "discover",
            ["declare_liveliness_subscriber", "liveliness_query"],
            IN,
            k["graph"] + k["history"],
        ),
        _rule(p + "cache", ["declare_queryable"], IN, k["history"]),
        _rule(p + "replay", ["reply"], IN, k["latched"]),
        _rule(p + "history", ["query"], IN, k["history"]),
        _rule(p + "queried", ["query"], OUT, k["history"]),
        _rule(p + "answered", ["reply"], OUT, k["graph"] + k["latched"]),
    ]


def detector_rules(detector_id: str) -> list[dict]:
    """What detector ``detector_id`` may send and receive (any robot's RGB, its own detections)."""
    d, inst = detector_id, detector_instance(detector_id)
    p = f"detector:{d}:"
    return [
        _rule(p + "subscribe", ["declare_subscriber"], IN, [keys.camera_rgb(ANY)]),
        _rule(p + "receive", ["put"], OUT, [keys.camera_rgb(ANY)]),
        _rule(
            p + "publish",
            ["put"],
            IN,
            [keys.detections(ANY, d), keys.status(ANY, inst)],
        ),
        _rule(p + "announce", ["liveliness_token"], IN, [keys.alive(ANY, inst)]),
        _rule(
            p + "interest",
            ["declare_subscriber"],
            OUT,
            # a recorder's subscription to everything too (see robot_rules)
            [keys.detections(ANY, ANY), keys.status(ANY, ANY), keys.everything(ANY)],
        ),
    ]


def client_rules() -> list[dict]:
    """What a client (``wastedepth query``, ``wastedepth status``) may send and receive."""
    watched = [keys.objects(ANY), keys.status(ANY, ANY)]
    p = "client:"
    return [
        _rule(p + "ask", ["query"], IN, [keys.query_objects(ANY), keys.query_map(ANY)]),
        _rule(
            p + "answered",
            ["reply"],
            OUT,
            [keys.query_objects(ANY), keys.query_map(ANY), keys.alive(ANY, ANY)],
        ),
        _rule(p + "subscribe", ["declare_subscriber"], IN, watched),
        _rule(p + "receive", ["put", "delete"], OUT, watched),
        _rule(
            p + "liveliness",
            ["declare_liveliness_subscriber", "liveliness_query"],
            IN,
            [keys.alive(ANY, ANY)],
        ),
        _rule(p + "alive", ["liveliness_token"], OUT, [keys.alive(ANY, ANY)]),
    ]


def recorder_rules() -> list[dict]:
    """What a recorder (``wastedepth record``) may send and receive: it subscribes to and
    receives every robot's keys, and nothing more."""
    recorded = [keys.everything(ANY)]
    p = "recorder:"
    return [
        _rule(p + "subscribe", ["declare_subscriber"], IN, recorded),
        _rule(p + "receive", ["put", "delete"], OUT, recorded),
    ]


def access_control(
    identities: Iterable[Identity], ros2_domains: Mapping[str, int | Iterable[int]] | None = None
) -> dict:
    """The router's ``access_control`` config for these identities (JSON-ready, deny by default).

    One subject per robot, robot service (ingest, fusion) and detector (their rules name them),
    one for all clients, one for all recorders. ``ros2_domains`` (robot name -> ROS domain id, or
    ids): the robots that are ROS 2 robots on rmw_zenoh also get :func:`ros2_rules` for each
    domain, on the robot's certificate (its ROS side) and on its ingest's and fusion's.
    Deterministic: the same identities in any order give the same config.
    """
    idents = sorted(set(identities), key=lambda i: (i.role, i.name))
    ros2_domains = dict(ros2_domains or {})
    unknown = sorted(set(ros2_domains) - {i.name for i in idents if i.role == "robot"})
    if unknown:
        raise ConfigError(f"ROS 2 domain for robot(s) without a certificate: {', '.join(unknown)}")
    rules: list[dict] = []
    subjects: list[dict] = []
    policies: list[dict] = []

    def add(subject_id: str, cns: list[str], its_rules: list[dict]) -> None:
        rules.extend(its_rules)
        subjects.append({"id": subject_id, "cert_common_names": cns})
        policies.append(
            {"id": subject_id, "rules": [r["id"] for r in its_rules], "subjects": [subject_id]}
        )

    per_name = {
        "robot": robot_rules,
        "ingest": ingest_rules,
        "fusion": fusion_rules,
        "detector": detector_rules,
    }
    for ident in idents:
        if ident.role not in per_name:
            continue
        its = per_name[ident.role](ident.name)
        if ident.role in ROS2_ROLES:
            doms = ros2_domains.get(ident.name, ())
            doms = sorted({int(doms)} if isinstance(doms, int) else set(map(int, doms)))
            its += [r for d in doms for r in ros2_rules(ident.name, d, ident.role)]
        add(ident.common_name, [ident.common_name], its)
    clients = [i.common_name for i in idents if i.role == "client"]
    if clients:
        add("clients", clients, client_rules())
    recorders = [i.common_name for i in idents if i.role == "recorder"]
    if recorders:
        add("recorders", recorders, recorder_rules())
    return {
        "enabled": True,
        "default_permission": "deny",
        "rules": rules,
        "subjects": subjects,
        "policies": policies,
    }
