"""The human-models benchmark's episode windows: spread over a recording, never an empty one."""

from __future__ import annotations

import sys
from pathlib import Path

import numpy as np

sys.path.insert(0, str(Path(__file__).resolve().parent.parent / "benchmarks"))
import bench_humans  # noqa: E402

DURATION = 15.0  # [s] per episode


def _write_tracks(path: Path, busy: list[tuple[float, float]], frame_step: int = 10) -> None:
    """A track file 'frame ped x y' with one person crossing zara1's scene (again and again)
    through each busy span [s]: samples 0.4 s apart, `frame_step` frame numbers each, as the
    ETH/UCY files count them."""
    lines, ped = [], 1
    for t0, t1 in busy:
        for k, t in enumerate(np.arange(t0, t1, 0.4)):
            lines.append(f"{int(round(t / 0.4)) * frame_step} {ped} {1.0 + (0.2 * k) % 13:.3f} 5.0")
        ped += 1
    path.write_text("\n".join(lines) + "\n", encoding="utf-8")


def test_episodes_skip_a_gap_in_the_recording(tmp_path):
    """People in [0, 60] s and [200, 300] s only: at 20 episodes some evenly spread windows
    fall in the gap; each is moved to a window somebody walks through, and every episode's
    scenario loads (an empty window is refused with an error naming humans.start)."""
    pop = bench_humans.POPULATIONS["crowds_zara03"]  # read from --tracks-dir, on zara1's scene
    _write_tracks(tmp_path / pop.tracks, [(0.0, 60.0), (200.0, 300.0)])
    settings = bench_humans._settings(pop, tmp_path, ())
    eps = bench_humans.episodes(pop, settings, 20, 0, DURATION)
    assert [seed for seed, _ in eps] == list(range(20))
    from hmpcc.contract.scenario import load_scenario, with_overrides

    starts = []
    for _, s in eps:
        scenario = with_overrides(load_scenario(pop.scenario), duration=DURATION, settings=s)
        starts.append(scenario.humans.start)
    spans = bench_humans._recording(scenario)
    window = DURATION * scenario.humans.time_scale
    assert bench_humans._peopled(np.array(starts), window, spans).all()
    assert len(set(starts)) >= 10  # still spread over both busy spans
    assert min(starts) < 60.0 and max(starts) > 200.0
