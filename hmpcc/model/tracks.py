"""Recorded pedestrian tracks in the ETH/UCY `frame ped x y` layout, read into plain arrays.

A file has one sample per line: frame id, pedestrian id, x [m], y [m], separated by tabs or
spaces (`#` starts a comment; blank lines are skipped). Files ending in `.gz` are read
transparently. A sample's time is (frame − first frame) / frame step × `track_dt`, the frame
step being the smallest difference between two distinct frame ids of the file (10 in the
Social-GAN files), and time 0 the file's first frame. A pedestrian's samples more than `gap`
seconds apart end its track and start a new one under a new id, so a person who leaves and
comes back is two tracks (nothing is invented in between).  `read_tracks` returns the tracks
sorted by id.

>>> import io, tempfile, os
>>> text = "0 1 0.0 0.0\\n10 1 1.0 0.0\\n10 2 5.0 5.0\\n20 1 2.0 0.0\\n"
>>> with tempfile.TemporaryDirectory() as d:
...     path = os.path.join(d, "tiny.txt")
...     _ = open(path, "w").write(text)
...     tracks = read_tracks(path, track_dt=0.4)
>>> [(tr.id, tr.ped, tr.t.tolist()) for tr in tracks]
[(1, 1, [0.0, 0.4, 0.8]), (2, 2, [0.4])]
>>> transform(np.array([[1.0, 0.0]]), mirror=True, rotate_deg=90.0, offset=(1.0, 1.0)).round(9)
array([[1., 0.]])
"""

from __future__ import annotations

import gzip
import math
from dataclasses import dataclass
from pathlib import Path

import numpy as np

GAP = 2.0  # [s] samples of one pedestrian further apart than this split its track (DESIGN §5)


@dataclass(frozen=True, slots=True)
class Track:
    """One pedestrian's uninterrupted track.

    `id`: the file's pedestrian id for a pedestrian's first track; a track split off by a gap
    gets a new id, after the file's largest, in order of appearance; `ped`: the file's id;
    `t`: (n,) [s] from the file's first frame, strictly increasing; `xy`: (n, 2) [m].
    """

    id: int
    ped: int
    t: np.ndarray
    xy: np.ndarray

    @property
    def start(self) -> float:
        """Time of the first sample [s]."""
        return float(self.t[0])

    @property
    def end(self) -> float:
        """Time of the last sample [s]."""
        return float(self.t[-1])


def _open_text(path: Path):
    if path.suffix == ".gz":
        return gzip.open(path, "rt", encoding="utf-8")
    return path.open("r", encoding="utf-8")


def _parse(path: Path) -> np.ndarray:
    """Rows of (line number, frame, ped, x, y) as floats; ValueError naming file and line."""
    rows: list[tuple[float, float, float, float, float]] = []
    try:
        with _open_text(path) as f:
            for lineno, line in enumerate(f, start=1):
                body = line.split("#", 1)[0].strip()
                if not body:
                    continue
                parts = body.split()
                if len(parts) != 4:
                    raise ValueError(
                        f"{path}: line {lineno}: expected 4 columns 'frame ped x y', "
                        f"got {len(parts)}: {line.strip()!r}"
                    )
                try:
                    frame, ped, x, y = (float(p) for p in parts)
                except ValueError:
                    raise ValueError(
                        f"{path}: line {lineno}: not numbers: {line.strip()!r}"
                    ) from None
                if not all(math.isfinite(v) for v in (frame, ped, x, y)):
                    raise ValueError(f"{path}: line {lineno}: not finite: {line.strip()!r}")
                if frame != round(frame) or ped != round(ped):
                    raise ValueError(
                        f"{path}: line {lineno}: frame and ped must be whole numbers: "
                        f"{line.strip()!r}"
                    )
                rows.append((lineno, frame, ped, x, y))
    except (OSError, EOFError, UnicodeDecodeError, gzip.BadGzipFile) as exc:
        raise ValueError(f"{path}: cannot read track file: {exc}") from None
    if not rows:
        raise ValueError(f"{path}: no samples in track file")
    return np.array(rows, dtype=float)


def read_tracks(path, track_dt: float, gap: float = GAP) -> list[Track]:
    """Read a `frame ped x y` file into tracks (see the module docstring for the clock).

    `track_dt` [s] per frame step (> 0); `gap` [s] (> 0): a larger time between two samples of
    one pedestrian splits its track. Raises ValueError naming the file (and the line) for a
    missing, unreadable or malformed file, or a pedestrian with two samples in one frame.
    """
    path = Path(path)
    if not (math.isfinite(track_dt) and track_dt > 0):
        raise ValueError(f"{path}: track_dt must be > 0 [s], got {track_dt!r}")
    if not (math.isfinite(gap) and gap > 0):
        raise ValueError(f"{path}: gap must be > 0 [s], got {gap!r}")
    if not path.is_file():
        raise ValueError(f"{path}: track file not found")
    rows = _parse(path)
    lines, frames, peds = rows[:, 0].astype(int), rows[:, 1], rows[:, 2].astype(int)
    distinct = np.unique(frames)
    step = float(np.min(np.diff(distinct))) if distinct.size > 1 else 1.0
    times = (frames - distinct[0]) / step * track_dt

    pieces: list[tuple[float, int, np.ndarray, np.ndarray]] = []
    for ped in np.unique(peds):
        idx = np.flatnonzero(peds == ped)
        idx = idx[np.argsort(frames[idx], kind="stable")]
        same = np.flatnonzero(np.diff(frames[idx]) == 0)
        if same.size:
            raise ValueError(
                f"{path}: line {lines[idx[same[0] + 1]]}: pedestrian {ped} has two samples "
                f"in frame {frames[idx[same[0]]]:g}"
            )
        t, xy = times[idx], rows[idx, 3:5]
        cuts = np.flatnonzero(np.diff(t) > gap) + 1
        for t_part, xy_part in zip(np.split(t, cuts), np.split(xy, cuts), strict=True):
            pieces.append((float(t_part[0]), int(ped), t_part.copy(), xy_part.copy()))
    # a pedestrian's first track keeps the file's id (h12 in a run is ped 12 of its file); the
    # later tracks of split pedestrians get new ids after the largest, in order of appearance
    pieces.sort(key=lambda p: (p[0], p[1]))
    next_id = int(peds.max()) + 1
    named: set[int] = set()
    tracks = []
    for _, ped, t, xy in pieces:
        if ped in named:
            tid, next_id = next_id, next_id + 1
        else:
            tid = ped
            named.add(ped)
        tracks.append(Track(id=tid, ped=ped, t=t, xy=xy))
    return sorted(tracks, key=lambda tr: tr.id)


def transform(xy, mirror: bool = False, rotate_deg: float = 0.0, offset=(0.0, 0.0)) -> np.ndarray:
    """Map file coordinates to scenario coordinates: x → −x if `mirror` (first), then rotate by
    `rotate_deg` [deg] counter-clockwise about the origin, then add `offset` [m].

    `xy`: (n, 2) [m]; returns a new (n, 2) array.
    """
    out = np.array(xy, dtype=float).reshape(-1, 2)
    if mirror:
        out[:, 0] = -out[:, 0]
    if rotate_deg:
        a = math.radians(rotate_deg)
        c, s = math.cos(a), math.sin(a)
        out = out @ np.array([[c, s], [-s, c]])
    return out + np.asarray(offset, dtype=float).reshape(1, 2)


def transformed(tracks, mirror: bool = False, rotate_deg: float = 0.0,
                offset=(0.0, 0.0)) -> list[Track]:
    """The tracks with their positions mapped by `transform` (ids, peds and times kept)."""
    return [Track(id=tr.id, ped=tr.ped, t=tr.t, xy=transform(tr.xy, mirror, rotate_deg, offset))
            for tr in tracks]


def interpolate(track: Track, t: float) -> tuple[np.ndarray, float]:
    """Position (2,) [m] at time `t` [s] (linear between samples) and heading [rad] of the
    segment `t` falls on (the last segment's at the last sample; 0 for a single sample).
    `t` must lie in [track.start, track.end]."""
    k = int(np.searchsorted(track.t, t, side="right")) - 1
    k = min(max(k, 0), len(track.t) - 1)
    if len(track.t) == 1:
        return track.xy[0].copy(), 0.0
    seg = min(k, len(track.t) - 2)
    t0, t1 = track.t[seg], track.t[seg + 1]
    a, b = track.xy[seg], track.xy[seg + 1]
    w = (t - t0) / (t1 - t0)
    xy = a + w * (b - a) if k < len(track.t) - 1 else track.xy[-1].copy()
    d = b - a
    return xy, float(np.arctan2(d[1], d[0]))


TIME_EPS = 1e-9  # [s] a run time that lands on a first or last sample by rounding still counts


def positions_at(tracks, t: float) -> tuple[np.ndarray, np.ndarray, np.ndarray]:
    """Who is recorded at time `t` [s] and where: ids (n,) int, xy (n, 2) [m], heading (n,)
    [rad], in the order of `tracks`; a track exists from its first to its last sample."""
    ids, xy, heading = [], [], []
    for tr in tracks:
        if tr.t[0] - TIME_EPS <= t <= tr.t[-1] + TIME_EPS:
            p, h = interpolate(tr, min(max(t, tr.t[0]), tr.t[-1]))
            ids.append(tr.id)
            xy.append(p)
            heading.append(h)
    return (np.array(ids, dtype=int), np.array(xy, float).reshape(-1, 2),
            np.array(heading, float))
