"""The recorded pedestrians of a `humans.model = "replay"` scenario: reading and checking them.

The track file is read once per (path, size, mtime, track_dt, transform) and shared by the
checks, the drawing of robot starts and the world's replay model (`world.humans.replay`), so a
scenario that validates is one the world can replay.
"""

from __future__ import annotations

import functools
import os

import numpy as np
import shapely

from hmpcc.contract.scenario.fields import Invalid
from hmpcc.model.tracks import Track, positions_at, read_tracks, transformed

MAX_TRACK_DT = 60.0  # [s] per frame step: a stated limit (the recordings have 0.4 s)
MAX_TIME_SCALE = 100.0
MAX_START = 1e6  # [s]
MAX_OFFSET = 1e6  # [m], as every coordinate (limits.MAX_COORD)


@functools.lru_cache(maxsize=16)
def _cached(path: str, size: int, mtime_ns: int, track_dt: float, mirror: bool, rotate: float,
            offset: tuple[float, float]) -> tuple[Track, ...]:
    tracks = transformed(read_tracks(path, track_dt), mirror, rotate, offset)
    for tr in tracks:  # shared between callers: nobody may change them
        tr.t.setflags(write=False)
        tr.xy.setflags(write=False)
    return tuple(tracks)


def replay_tracks(h) -> tuple[Track, ...]:
    """The tracks of `h` (a `HumansConfig` with `model = "replay"`) in scenario coordinates.

    Raises `Invalid` at ``humans.tracks`` for a missing or malformed file (the message names the
    file and the line).
    """
    if not h.tracks:
        raise Invalid("humans.tracks", 'must name a track file when humans.model = "replay"')
    path = os.path.abspath(h.tracks)
    try:
        st = os.stat(path)
    except OSError as e:
        raise Invalid("humans.tracks", f"{path}: cannot read the track file ({e.strerror})") \
            from None
    try:
        return _cached(path, st.st_size, st.st_mtime_ns, h.track_dt, h.mirror, h.rotate,
                       tuple(h.offset))
    except ValueError as e:
        raise Invalid("humans.tracks", str(e)) from None


def recording_time(h, run_time: float) -> float:
    """The recording's time [s] at run time `run_time` [s]: start + run time × time_scale."""
    return h.start + run_time * h.time_scale


def replay_at(h, tracks, boundary, run_time: float):
    """ids (n,), xy (n, 2) [m], heading (n,) [rad] of the pedestrians recorded at `run_time`
    and inside `boundary` (a shapely polygon, edge included)."""
    ids, xy, heading = positions_at(tracks, recording_time(h, run_time))
    inside = shapely.intersects_xy(boundary, xy[:, 0], xy[:, 1]) if len(ids) else \
        np.zeros(0, bool)
    return ids[inside], xy[inside], heading[inside]


def check_replay(h, boundary, duration: float) -> None:
    """A replay that can run: bounded numbers, a readable file, and someone recorded inside the
    boundary during the run (else a transform that puts every person outside is reported).
    `boundary`: shapely polygon; `duration` [s] of the run."""
    for key, value, limit in (("humans.track_dt", h.track_dt, MAX_TRACK_DT),
                              ("humans.time_scale", h.time_scale, MAX_TIME_SCALE),
                              ("humans.start", h.start, MAX_START),
                              ("humans.rotate", h.rotate, 1e6)):
        if abs(value) > limit:
            raise Invalid(key, f"must be at most {limit:g} in magnitude (a stated limit), "
                               f"got {value:g}")
    for x in h.offset:
        if abs(x) > MAX_OFFSET:
            raise Invalid("humans.offset", f"must be at most {MAX_OFFSET:g} m in magnitude "
                                           f"(a stated limit), got {x:g}")
    if h.initial:
        raise Invalid("humans.initial", 'is not used by humans.model = "replay" (the recording '
                                        "says where everyone is); leave it out")
    tracks = replay_tracks(h)
    where = f"track file {os.path.abspath(h.tracks)}"
    end = max(tr.end for tr in tracks)
    if h.start > end:
        raise Invalid("humans.start", f"{h.start:g} s is after the end of the recording "
                                      f"({end:g} s, {where})")
    t0, t1 = recording_time(h, 0.0), recording_time(h, duration)
    samples = [tr.xy[(tr.t >= t0 - 1e-9) & (tr.t <= t1 + 1e-9)] for tr in tracks]
    xy = np.vstack([s for s in samples if len(s)] or [np.zeros((0, 2))])
    if len(xy) and shapely.intersects_xy(boundary, xy[:, 0], xy[:, 1]).any():
        return
    if not len(xy):
        raise Invalid("humans.start", f"nobody is recorded between {t0:g} and {t1:g} s of the "
                                      f"recording ({where})")
    lo, hi = xy.min(axis=0), xy.max(axis=0)
    raise Invalid("humans.offset",
                  f"every recorded person lies outside environment.boundary during the run: "
                  f"after mirror = {str(h.mirror).lower()}, rotate = {h.rotate:g}, offset = "
                  f"{list(h.offset)} they span x in [{lo[0]:.3g}, {hi[0]:.3g}], y in "
                  f"[{lo[1]:.3g}, {hi[1]:.3g}] m ({where})")


def boundary_polygon(env) -> shapely.Polygon:
    """The boundary polygon of an `EnvironmentConfig`."""
    return shapely.Polygon(env.boundary)


def absolute_tracks(d: dict, folder) -> dict:
    """The TOML-shaped scenario `d` with a relative ``humans.tracks`` read from `folder` (the
    scenario file's folder when loading a file, the working directory otherwise); `d` is not
    modified.  A run's scenario.toml thus names the file absolutely, and reproduces the run
    from anywhere on the machine."""
    humans = d.get("humans")
    if not isinstance(humans, dict) or not isinstance(humans.get("tracks"), str) \
            or not humans["tracks"] or os.path.isabs(humans["tracks"]):
        return d
    path = os.path.normpath(os.path.join(os.fspath(folder), humans["tracks"]))
    return {**d, "humans": {**humans, "tracks": path}}
