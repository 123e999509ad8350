"""The view's data from a finished run folder: any step on request, the whole series at once."""

from __future__ import annotations

import functools
import json
import threading
from pathlib import Path

from hmpcc_launch.view.runfolder import RunFolder, load_run_folder
from hmpcc_launch.view.scene import EventTracker, FrameBuilder, map_json, scene_map_from_scenario

FRAME_CACHE = 256  # frames kept (JSON bytes); a frame of 50 robots is ~20-100 kB


def _dumps(value) -> bytes:
    return json.dumps(value, separators=(",", ":"), allow_nan=False).encode()


def _finite(x: float) -> float | None:
    return x if x == x and abs(x) != float("inf") else None


class ReplaySource:
    """Serves one run folder to the page (thread-safe: frames are built under a lock)."""

    mode = "replay"

    def __init__(self, run_dir: str | Path):
        self.run: RunFolder = load_run_folder(run_dir)
        self.map = scene_map_from_scenario(self.run.scenario)
        self.builder = FrameBuilder(self.map)
        self._map_json = _dumps(map_json(self.map))
        self._lock = threading.Lock()
        self._frame = functools.lru_cache(maxsize=FRAME_CACHE)(self._build)
        self.events = self._events()
        self.points = self._points()

    def _points(self) -> list[list]:
        m = self.run.metrics
        return [[int(s), float(t), _finite(float(h)), _finite(float(e))]
                for s, t, h, e in zip(m["step"], m["t"], m["H"], m["E"], strict=True)]

    def _events(self) -> list[dict]:
        tracker = EventTracker()
        failures = self.run.failures()
        out = []
        for step in self.run.steps:
            robots = self.run.agents(step, "robot")
            intr = self.builder.intrusions(robots, self.run.agents(step, "human"))
            out += tracker.update(step, self.run.t(step), robots, intr, failures)
        return out

    def info(self) -> dict:
        s = self.run.scenario
        steps = self.run.steps
        summary = self.run.summary or {}
        return {"mode": self.mode, "title": self.map.title, "path": str(self.run.path),
                "first": steps[0], "last": steps[-1], "dt": s.dt,
                "robots": s.robots.count, "humans": s.humans.count,
                "has_plans": self.run.plans is not None,
                "has_predictions": self.run.predictions is not None,
                "success": summary.get("success"), "safe": summary.get("safe")}

    def map_json(self) -> bytes:
        return self._map_json

    def frame_at(self, step: int) -> bytes | None:
        """The frame of ``step`` (else of the last recorded step before it, or the first) as
        JSON bytes."""
        step = self.run.step_at_or_before(int(step))  # a gap or beyond: at once, no search
        with self._lock:
            return self._frame(step)

    def _build(self, step: int) -> bytes:
        run = self.run
        frame = self.builder.frame(step, run.t(step), run.agents(step, "robot"),
                                   run.agents(step, "human"), run.plans_at(step),
                                   run.predictions_at(step))
        m = run.metrics_at(step)
        frame["H"] = _finite(m.get("H", float("nan")))
        frame["E"] = _finite(m.get("E", float("nan")))
        return _dumps({"seq": step, "frame": frame})

    def series(self, points: int = 0, events: int = 0) -> bytes:
        """H and E per step ([step, t, H, E]) and the events, from the given indices on."""
        return _dumps({"points": self.points[max(points, 0):],
                       "events": self.events[max(events, 0):], "complete": True})

    def close(self) -> None:
        pass
