"""Fusion's side of its query endpoints (a part of
:class:`~wastedepth.services.fusion.FusionService`): the latest objects handed to the endpoint
(:mod:`fusion_query`) and to the query process (:mod:`query_process`), the waste map's queries,
and the counts and texts they share.
"""

from __future__ import annotations

import time

from wastedepth.schemas import keys
from wastedepth.services.fusion_map import map_answer, remove_answer
from wastedepth.services.fusion_objects import Latest
from wastedepth.services.query_link import split_refused
from wastedepth.services.query_parent import QueryProcess


class Serving:
    """The query glue. Uses the service's ``rt``, ``args``, ``robot``, ``endpoint``,
    ``answers``, ``recompute``, ``query_process``, ``waste_map``/``map_lock``, ``pipeline``."""

    def on_map_query(self, req) -> list[tuple[str, bytes, str]]:
        """``query/map``: the waste map, filtered (:mod:`fusion_map`); bad input -> InputError."""
        with self.map_lock:
            payload, enc = map_answer(self.robot, self.waste_map, req.params, time.time_ns())
        self.rt.count("map_queries")
        return [(keys.query_map(self.robot), payload, enc)]

    def on_map_remove(self, req) -> list[tuple[str, bytes, str]]:
        """``map/remove?id=N``: forget entry N (picked up); answers the map left."""
        with self.map_lock:
            payload, enc = remove_answer(self.robot, self.waste_map, req.params, time.time_ns())
        self.rt.count("map_removed")
        return [(keys.map_remove(self.robot), payload, enc)]

    def serve(self, latest: Latest) -> None:
        """Queries are answered from ``latest`` from now on (by the query process, when there
        is one, once it has been handed over); the recomputations asked lately start for it at
        once (see :class:`fusion_query.Recomputer`)."""
        self.latest = latest
        self.endpoint.serve(latest)
        if self.query_process is not None:
            self.query_process.serve(latest)
        self.recompute.new_latest(latest)

    def on_query(self, req) -> list[tuple[str, bytes, str]] | None:
        """Answer a query in this process (``--no-query-process``): see
        :class:`fusion_query.QueryEndpoint`."""
        return self.endpoint.on_query(req)

    def start_query_process(self) -> None:
        """Serve the queryable from a process of its own (:mod:`query_process`), which this
        process hands every latest and does the recomputations for."""
        self.query_process = QueryProcess(
            self.args,
            recompute=self.recompute,
            answers=self.answers,
            latest=lambda: self.latest,
            count=self.rt.count,
            busy_text=self.busy_text(),
            answer_before=self.answer_before(),
            info=self.rt.info,
        )
        self.query_process.start()
        self.rt.rates["queries"] = self.query_process.rate

    def query_process_counters(self) -> dict[str, int]:
        """The query process's counters, added to this process's of the same name."""
        if self.query_process is None:
            return {}
        own = self.rt.counters
        plain, _ = split_refused(self.query_process.counters())
        return {k: v + own.get(k, 0) for k, v in plain.items()}

    def query_process_refused(self) -> dict[str, int]:
        """The queries the query process refused, by reason (summed over its restarts)."""
        if self.query_process is None:
            return {}
        return split_refused(self.query_process.counters())[1]

    def computed_ahead(self, latest: Latest, p: dict, replies: list) -> None:
        """An answer computed ahead for a new frame: the query process keeps it for its
        queries."""
        if self.query_process is not None:
            self.query_process.computed_ahead(latest, p, replies)

    def current_pipeline(self):
        with self.pipe_lock:
            return self.pipeline

    def count_query(self, name: str, n: int = 1) -> None:
        if name == "queries":
            self.rt.tick("queries")
        self.rt.count(name, n)

    def count_recompute(self, name: str, n: int = 1) -> None:
        """The Recomputer's counts; with a query process, the queries answered ``busy`` and
        those that joined a computation under way are counted there, one by one (here only the
        requests it forwarded are seen, some of them for no query waiting)."""
        if self.query_process is None or name not in ("queries_busy", "recompute_joined"):
            self.rt.count(name, n)

    def answer_before(self) -> float:
        """For how long (s) after a frame was replaced a recomputing query may get its answer
        while the newest one's is computed ahead (see :class:`fusion_query.QueryEndpoint`):
        ``--stale-after``, or 0 (never) with ``--no-query-before`` or ``--query-ahead 0``."""
        on = self.args.query_before and self.args.query_ahead > 0
        return self.args.stale_after if on else 0.0

    def busy_text(self) -> str:
        return (
            f"busy: {self.args.query_backlog} recomputing queries wait already; "
            "ask again, or without method/shrink"
        )

    def answer(self, latest: Latest, p: dict) -> list[tuple[str, bytes, str]]:
        return self.endpoint.answer(latest, p)
