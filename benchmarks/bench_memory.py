"""Benchmark of the memory of one robot's ``wastedepth up`` (issue 25): RSS, PSS and USS of
every process, summed from Linux's ``/proc/<pid>/smaps_rollup``. Prints numbers; asserts nothing.

Each round starts ``wastedepth up`` afresh (the simulator on paper_exp1, the bundled detector,
fusion; ``--standby-after`` short so that the spares come soon), waits for its objects, for a
ready spare of each service (with spares), and ``--settle`` s more of objects, then samples the
whole process tree every ``--period`` s for ``--samples`` samples: ``up`` itself (supervisor and
router), each service, fusion's query process and the spares. Rounds with spares and with
``--no-standby`` alternate, so both are measured in the same run and load.

- **RSS**: the pages each process has in memory, counted in full in every process that maps
  them (the libraries, the Zenoh shared-memory pools, pages shared after a fork), so the sum
  counts a shared page once per process;
- **PSS**: each page divided by the number of processes that map it: the sum is the memory
  the run really takes;
- **USS**: the pages only that process maps (Private_Clean + Private_Dirty): what ending it
  frees.

Per process: the median over the samples; the published numbers (``result`` lines, see
``benchlib``) are the totals over the samples of all rounds: with spares, their ratio to the
same run's total without them (what the spares cost); without spares, their ratio to as many
bare processes (an interpreter that imported numpy and zenoh-python and opened a Zenoh session to
the same router, measured in the same run): how much the services weigh above an empty process
of the same kind. ``--baseline PYTHON`` (with ``--baseline-path`` as its ``PYTHONPATH``; none by
default) alternates rounds of another checkout, and its totals are printed beside this one's,
with the ratio of this one's to them.

``up`` is the benchmark's subject: if it exits, or does not give what a round waits for, the
benchmark stops at once with a non-zero status and up's last lines; so it does if a service
dropped a message for a fault of its own (``rejected message (internal)`` in its log).
``--quick``: one round of each, two samples, a second of settling.

    python benchmarks/bench_memory.py
    python benchmarks/bench_memory.py --rounds 3 --baseline /work/main/.venv/bin/python
    python benchmarks/bench_memory.py --quick
"""

from __future__ import annotations

import argparse
import os
import subprocess
import sys
import tempfile
import time
from collections import defaultdict
from pathlib import Path

import numpy as np
from bench_restart import SERVICES, Watch, free_port, spare_ready
from benchlib import BenchFailed, Subjects, add_quick, load, result, run_main

FIELDS = ("Rss", "Pss", "Uss", "Pss_Anon", "Pss_File", "Pss_Shmem", "Threads")
BARE = """
import sys, numpy, zenoh
conf = zenoh.Config()
conf.insert_json5("mode", '"client"')
conf.insert_json5("connect/endpoints", '["%s"]')
conf.insert_json5("scouting/multicast/enabled", "false")
with zenoh.open(conf) as s:
    s.declare_subscriber("bench/memory/bare", lambda _s: None)
    print("open", flush=True)
    sys.stdin.readline()
"""


def smaps(pid: int) -> dict[str, float]:
    """MB of ``pid``'s RSS, PSS, USS (private) and PSS by kind, and its thread count."""
    kb: dict[str, int] = {}
    for line in Path(f"/proc/{pid}/smaps_rollup").read_text().splitlines()[1:]:
        key, _, value = line.partition(":")
        kb[key] = int(value.split()[0])
    out = {k: kb.get(k, 0) / 1024 for k in ("Rss", "Pss", "Pss_Anon", "Pss_File", "Pss_Shmem")}
    out["Uss"] = (kb["Private_Clean"] + kb["Private_Dirty"]) / 1024
    out["Threads"] = len(os.listdir(f"/proc/{pid}/task"))
    return out


def process_tree(root: int) -> dict[int, str]:
    """``root`` and all its descendants: pid -> role (``up``, the service module's last part,
    ``+ spare`` for one started ``--standby``)."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, IndexError, ValueError):
                continue
    roles, todo = {}, [root]
    while todo:
        pid = todo.pop()
        try:
            cmd = Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")
        except OSError:
            continue
        mod = next((c.decode() for c in cmd if c.startswith(b"wastedepth.services.")), None)
        role = "up" if pid == root else (mod.rsplit(".", 1)[-1] if mod else "other")
        roles[pid] = role + (" spare" if b"--standby" in cmd else "")
        todo += [p for p, pp in parent.items() if pp == pid]
    return roles


def sample(root: int) -> dict[str, dict[str, float]]:
    """One sample of the tree: role -> fields (summed over the role's processes) and a total."""
    out: dict[str, dict[str, float]] = defaultdict(lambda: dict.fromkeys(FIELDS, 0.0))
    for pid, role in process_tree(root).items():
        try:
            s = smaps(pid)
        except (OSError, KeyError):  # it ended meanwhile
            continue
        for k in FIELDS:
            out[role][k] += s[k]
            out["total"][k] += s[k]
    return dict(out)


def bare_rss(endpoint: str, work: Path) -> dict[str, float]:
    """RSS, PSS and USS of one bare process (numpy, zenoh-python, a session to ``endpoint``)."""
    with Subjects(work / "bare") as subjects:
        p = subjects.start(
            "bare", [sys.executable, "-c", BARE % endpoint], stdout=subprocess.PIPE,
            stdin=subprocess.PIPE,
        )  # fmt: skip
        if p.stdout.readline().strip() != b"open":
            subjects.check()
        time.sleep(0.5)
        s = smaps(p.pid)
        p.stdin.close()
    return s


def internal_errors(log_dir: Path) -> None:
    """Fail when a service of the round dropped a message for a fault of its own (``rejected
    message (internal)``: an exception in its code): a service that fails at its work holds
    less than one doing it, and its memory says nothing of the service."""
    for log in sorted(log_dir.glob("*.log")):
        line = next((x for x in log.read_text(errors="replace").splitlines()
                     if "rejected message (internal)" in x), None)  # fmt: skip
        if line is not None:
            raise BenchFailed(f"{log.name}: a service failed at its work:\n    {line[:300]}")


def one_round(python: str, path: str | None, spares: bool, args, work: Path):
    """Start up (with or without spares), wait for objects (and ready spares), settle, sample.
    Returns ([samples], the bare process's smaps measured against the same router)."""
    endpoint = f"tcp/127.0.0.1:{free_port()}"
    log_dir = Path(tempfile.mkdtemp(dir=work))
    flags = ["--standby-after", f"{args.standby_after:g}"] if spares else ["--no-standby"]
    argv = [python, "-m", "wastedepth", "up", "--no-tty", "--listen", endpoint,
            "--log-dir", str(log_dir), *flags, *args.up_flag]  # fmt: skip
    env = dict(os.environ, PYTHONUNBUFFERED="1")
    env.pop("PYTHONPATH", None)
    if path:
        env["PYTHONPATH"] = path
    subjects = Subjects(log_dir)
    # The log folder as working directory: a checkout there would shadow the interpreter's own.
    up = subjects.start("up", argv, cwd=log_dir, env=env)
    watch = Watch(endpoint)
    try:
        now = time.time()
        subjects.wait_for(lambda: watch.objects_after(now), 180, "up's first objects")
        for service in SERVICES if spares else ():
            log = log_dir / f"{service}.log"
            subjects.wait_for(
                lambda log=log, service=service: spare_ready(up.pid, service, log),
                120,
                f"a ready spare of {service}",
                period=0.2,
            )
        subjects.sleep(args.settle)
        now = time.time()
        subjects.wait_for(lambda: watch.objects_after(now), 30, "objects before sampling")
        samples = []
        for _ in range(args.samples):
            samples.append(sample(up.pid))
            subjects.sleep(args.period)
        subjects.wait_for(lambda: watch.objects_after(now), 30, "objects after sampling")
        internal_errors(log_dir)
        bare = bare_rss(endpoint, log_dir)
    finally:
        watch.close()
        subjects.close(30)
    return samples, bare


def role_order(role: str) -> tuple[int, str]:
    base = role.removesuffix(" spare")
    known = ["up", *SERVICES, "query_process", "other"]
    return (known.index(base) if base in known else len(known), role)


def report(label: str, samples: list[dict[str, dict[str, float]]]) -> None:
    """Per role: median over the samples of each field."""
    roles = sorted({r for s in samples for r in s if r != "total"}, key=role_order)
    print(f"\n{label}: MB, median over {len(samples)} samples "
          "(RSS counts shared pages in every process; PSS divides them; USS: private)")  # fmt: skip
    print(f"  {'process':<22}" + "".join(f"{k:>10}" for k in FIELDS))
    for role in [*roles, "total"]:
        v = {k: float(np.median([s.get(role, {}).get(k, 0.0) for s in samples])) for k in FIELDS}
        print(f"  {role:<22}" + "".join(f"{v[k]:>10.1f}" for k in FIELDS))


def main() -> int:
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--rounds", type=int, default=2, help="up runs of each kind (default 2)")
    ap.add_argument("--samples", type=int, default=5, help="samples per run (default 5)")
    ap.add_argument("--period", type=float, default=1.0, help="s between samples (default 1)")
    ap.add_argument(
        "--settle",
        type=float,
        default=10.0,
        help="s of objects before sampling, once the spares are ready (default 10)",
    )
    ap.add_argument("--standby-after", type=float, default=2.0,
                    help="up's --standby-after (default 2)")  # fmt: skip
    ap.add_argument("--python", default=sys.executable, help="the interpreter that runs up")
    ap.add_argument("--path", default=os.environ.get("PYTHONPATH"),
                    help="its PYTHONPATH (default this one's)")  # fmt: skip
    ap.add_argument("--baseline", metavar="PYTHON", help="alternate rounds with this interpreter")
    ap.add_argument("--baseline-path", metavar="DIR", help="the baseline's PYTHONPATH (none)")
    ap.add_argument(
        "--up-flag", action="append", default=[], metavar="FLAG",
        help="a flag for every up run (repeatable; --up-flag=--x when it starts with -)",
    )  # fmt: skip
    add_quick(ap)
    args = ap.parse_args()
    if args.quick:
        args.rounds, args.samples, args.period, args.settle = 1, 2, 0.5, 1.0
    runs = {"this": (args.python, args.path)}
    if args.baseline:
        runs["baseline"] = (args.baseline, args.baseline_path)
    kinds = {"spares": True, "no_spares": False}
    samples: dict[tuple[str, str], list] = defaultdict(list)
    bare: list[dict[str, float]] = []
    print(load(), flush=True)
    work = Path(tempfile.mkdtemp(prefix="bench-memory-"))
    for i in range(args.rounds):
        order = [(lab, kind) for lab in runs for kind in kinds]
        order = order[i % len(order) :] + order[: i % len(order)]  # each variant first in turn
        for label, kind in order:
            python, path = runs[label]
            s, b = one_round(python, path, kinds[kind], args, work)
            samples[label, kind] += s
            bare.append(b)
            t = s[-1]["total"]
            print(f"round {i + 1} {label} {kind}: RSS {t['Rss']:.0f} MB, PSS {t['Pss']:.0f} MB "
                  f"({load()})", flush=True)  # fmt: skip
    for (label, kind), s in samples.items():
        python, path = runs[label]
        report(f"{label} {kind} ({python}, PYTHONPATH {path or 'unset'})", s)
    b = {k: float(np.median([x[k] for x in bare])) for k in ("Rss", "Pss", "Uss")}
    print(
        f"\na bare process (numpy, zenoh-python, a session): RSS {b['Rss']:.1f} MB, "
        f"PSS {b['Pss']:.1f}, USS {b['Uss']:.1f}\n"
    )
    totals = {key: {f: [x["total"][f] for x in s] for f in ("Rss", "Pss")}
              for key, s in samples.items()}  # fmt: skip
    n_procs = float(np.median([len(x) - 1 for x in samples["this", "no_spares"]]))
    for f, goal in (("Rss", "700 MB with spares, 500 without"), ("Pss", "")):
        name, unit = f.lower(), "MB"
        spares, none = totals["this", "spares"][f], totals["this", "no_spares"][f]
        vs = f"; target {goal}" if goal else ""
        ratio = lambda v, ref: float(np.median(v) / np.median(ref))  # noqa: E731
        result(f"memory_{name}_spares", spares, unit, ratio(spares, none),
               f"total {f.upper()} of up for one robot with its spares / without them, medians"
               + vs)  # fmt: skip
        result(f"memory_{name}_no_spares", none, unit, float(np.median(none) / (n_procs * b[f])),
               f"total {f.upper()} without spares / {n_procs:.0f} bare zenoh-python processes "
               f"({b[f]:.0f} MB each), medians" + vs)  # fmt: skip
        if args.baseline:
            for kind in kinds:
                this, base = totals["this", kind][f], totals["baseline", kind][f]
                print(
                    f"this / baseline, {f.upper()} {kind}: {ratio(this, base):.3f}x "
                    f"({np.median(this):.0f} / {np.median(base):.0f} MB)"
                )
    print(f"\n{load()}\nlogs in {work}")
    return 0


if __name__ == "__main__":
    raise SystemExit(run_main(main))
