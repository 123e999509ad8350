"""The human-models benchmark: episode windows spread over a recording (never an empty one), and
its cells' counts of arrivals."""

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


def test_a_cell_counts_arrivals_and_the_episodes_contact_free_but_for_them():
    """Contacts within ARRIVAL of the person's first step are arrivals; an episode whose every
    contact is one is contact-free but for arrivals, one with any other contact is not."""
    def run(seed, present_for):
        contacts = [{"by": "human", "present_for": t} for t in present_for]
        return {"population": "zara1", "held_out": False, "noise": 0.05, "occlusion": False,
                "controller": "hmpcc", "seed": seed, "closest": 0.2 if contacts else 0.8,
                "contacts": len(contacts), "by_robot": 0, "by_human": len(contacts),
                "arrivals": bench_humans.arrivals(contacts),
                "intrusion": bool(contacts), "intimate": 0.0, "personal": 0.0, "E": 0.8,
                "p50": 1.0, "p99": 2.0}

    assert bench_humans.arrivals([{"by": "robot"}]) == 0  # measured before present_for
    row = bench_humans.cell_row([run(0, []), run(1, [0.0, 0.5]), run(2, [0.3, 4.0]),
                                 run(3, [bench_humans.ARRIVAL])])
    assert (row["contact_free"], row["contacts_arrivals"]) == (1, 3)
    assert row["contact_free_but_arrivals"] == 2  # seeds 0 and 1
    assert "| 3 | 2/4 |" in bench_humans.markdown(row)
    assert "contact_free_per_draw" not in row  # one draw of the sensor: no per-draw counts
    draws = [{**run(0, []), "replicate": 0}, {**run(0, [2.0]), "replicate": 1},
             {**run(1, []), "replicate": 0}, {**run(1, []), "replicate": 1}]
    row = bench_humans.cell_row(draws)
    assert (row["episodes"], row["contact_free"], row["contact_free_per_draw"]) == (4, 3, [2, 1])


def test_a_replicate_is_the_same_episode_through_another_sensor_draw():
    from hmpcc_launch.batch.grid import replicate_settings

    assert replicate_settings(7, 0) == ()  # the episode as it runs without --replicates
    seeds = {replicate_settings(s, k)[0][1] for s in range(100) for k in range(1, 4)}
    assert len(seeds) == 300 and not seeds & set(range(100))  # no two draws share a stream


def test_replicates_run_each_episode_through_other_draws_under_its_own_cell(tmp_path):
    """Real in-process runs: 1 episode x 2 draws x 2 controllers on zara1, 0.5 s each."""
    import json

    assert bench_humans.main(["--populations", "zara1", "--episodes", "1", "--noise", "0.05",
                              "--duration", "0.5", "--replicates", "2", "--jobs", "1",
                              "--out", str(tmp_path)]) == 0
    cells = json.loads((tmp_path / "cells.json").read_text())["cells"]
    assert [(c["population"], c["controller"], c["episodes"]) for c in cells] == [
        ("zara1", "hmpcc", 2), ("zara1", "baseline", 2)]
    folders = sorted(p.name for p in (tmp_path / "runs").iterdir())
    assert folders == ["zara1-n0.05-off-baseline", "zara1-n0.05-off-hmpcc"]
    runs = sorted(p.name for p in (tmp_path / "runs" / folders[1]).iterdir())
    assert runs == ["000-seed0", "000-seed0-draw1"]
    scenario = (tmp_path / "runs" / folders[1] / runs[1] / "scenario.toml").read_text()
    assert "seed = 1000000" in scenario.split("[sensing]")[1].split("[")[0]
