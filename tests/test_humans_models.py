"""The world's human models: recorded pedestrians (replay), the social force crowd, the scenes.

Replay is checked against its file (tests/data/tiny_tracks.txt, described in its header, and
the shipped scenes, read here independently of `hmpcc.model.tracks`); the social force model
against the behaviour its papers publish; every model for lockstep == in-process.
"""

import csv
import gzip
import math
import shutil
from pathlib import Path

import numpy as np
import pytest

from hmpcc.contract.scenario import (
    Circle,
    EnvironmentConfig,
    HumansConfig,
    ScenarioError,
    dump_scenario,
    load_scenario,
    resolve,
    with_overrides,
)
from hmpcc.model.geometry import Environment
from hmpcc.model.tracks import positions_at, read_tracks, transform
from hmpcc_launch.inprocess import run_inprocess
from world.humans import ReplayCrowd, SocialForceCrowd
from world.sim import Simulation

from .distributed_util import endpoint, free_port, launch

DATA = Path(__file__).parent / "data"
TINY = DATA / "tiny_tracks.txt"
SCENES = ("eth", "hotel", "zara1", "zara2", "univ")
CM = 0.01  # [m] a replayed person is where its file says to this


def tiny_scenario(tmp_path, **humans) -> Path:
    """A scenario file next to a copy of the tiny track file, named relatively."""
    shutil.copy(TINY, tmp_path / "tiny.txt")
    keys = {"model": '"replay"', "tracks": '"tiny.txt"', "track_dt": 0.4, **humans}
    lines = "\n".join(f"{k} = {v}" for k, v in keys.items())
    path = tmp_path / "tiny.toml"
    path.write_text(f"""name = "tiny"
duration = 6.0
[environment]
boundary = [[-1.0, -1.0], [5.0, -1.0], [5.0, 5.0], [-1.0, 5.0]]
[density]
components = [{{ weight = 1.0, mean = [2.0, 2.0], cov = [[1.0, 0.0], [0.0, 1.0]] }}]
[robots]
count = 1
initial = [[4.0, 4.0]]
[humans]
{lines}
""")
    return path


# -- the track reader ----------------------------------------------------------------------


def test_tracks_are_timed_from_the_first_frame_and_split_at_gaps():
    tracks = read_tracks(TINY, track_dt=0.4)
    assert [(tr.id, tr.ped) for tr in tracks] == [(0, 7), (1, 9), (2, 3), (3, 3)]
    np.testing.assert_allclose(tracks[0].t, [0.0, 0.4, 0.8, 1.2, 1.6, 2.0], atol=1e-12)
    np.testing.assert_allclose(tracks[2].t, [0.4, 1.2, 2.0], atol=1e-12)  # frames 110, 130, 150
    np.testing.assert_allclose(tracks[3].t, [4.4, 5.2], atol=1e-12)  # after the 2.4 s gap
    np.testing.assert_allclose(tracks[3].xy, [[3.0, 3.0], [3.0, 3.5]])
    # a larger gap threshold keeps ped 3 in one track
    assert [tr.ped for tr in read_tracks(TINY, 0.4, gap=3.0)] == [7, 9, 3]


def test_a_gzip_track_file_reads_the_same(tmp_path):
    gz = tmp_path / "tiny.txt.gz"
    gz.write_bytes(gzip.compress(TINY.read_bytes()))
    a, b = read_tracks(TINY, 0.4), read_tracks(gz, 0.4)
    assert [(x.id, x.ped) for x in a] == [(x.id, x.ped) for x in b]
    for x, y in zip(a, b, strict=True):
        np.testing.assert_array_equal(x.xy, y.xy)
        np.testing.assert_array_equal(x.t, y.t)


@pytest.mark.parametrize("line, why", [("120 7 0.8", "expected 4 columns"),
                                       ("120 7 0.8 one", "not numbers"),
                                       ("120.5 7 0.8 1.0", "whole numbers"),
                                       ("100 7 5.0 5.0", "two samples in frame 100")])
def test_a_malformed_track_file_names_the_file_and_line(tmp_path, line, why):
    path = tmp_path / "bad.txt"
    path.write_text(TINY.read_text() + line + "\n")
    with pytest.raises(ValueError, match=why) as e:
        read_tracks(path, 0.4)
    n = len(TINY.read_text().splitlines()) + 1
    assert str(path) in str(e.value) and f"line {n}" in str(e.value)


def test_the_transform_mirrors_then_rotates_then_offsets():
    xy = np.array([[1.0, 2.0], [-3.0, 0.5]])
    out = transform(xy, mirror=True, rotate_deg=90.0, offset=(10.0, -1.0))
    # mirror: (-1, 2), (3, 0.5); rotate 90 deg CCW: (x, y) -> (-y, x); then the offset
    np.testing.assert_allclose(out, [[-2.0 + 10.0, -1.0 - 1.0], [-0.5 + 10.0, 3.0 - 1.0]],
                               atol=1e-12)
    np.testing.assert_array_equal(transform(xy), xy)


def test_positions_between_samples_are_linear():
    tracks = read_tracks(TINY, 0.4)
    ids, xy, heading = positions_at(tracks, 0.5)  # ped 7 at x = 0.5, ped 9 at 4.25, ped 3
    assert ids.tolist() == [0, 1, 2]
    np.testing.assert_allclose(xy, [[0.5, 1.0], [5.25, 1.0], [1.0, 3.0625]], atol=1e-12)
    np.testing.assert_allclose(heading, [0.0, 0.0, math.pi / 2], atol=1e-12)
    assert positions_at(tracks, 3.0)[0].tolist() == []  # in ped 3's gap, after 7 and 9 ended


# -- the replay model ------------------------------------------------------------------------


def test_a_replayed_person_is_where_its_file_says(tmp_path):
    """Every step of a run: each person present is the file's interpolated, transformed sample
    (to 1 cm; in fact to 1e-9), only while inside the boundary, under the track's id."""
    s = resolve(load_scenario(tiny_scenario(tmp_path, start=0.2, time_scale=0.9, mirror="true",
                                            rotate=90.0, offset="[4.0, 4.0]")))
    sim = Simulation(s)
    tracks = read_tracks(TINY, 0.4)
    boundary = np.array([[-1.0, 5.0], [-1.0, 5.0]])  # x range, y range
    seen_ids = set()
    for k in range(s.steps + 1):
        tau = 0.2 + 0.9 * k * s.dt
        ids, xy, _ = positions_at(tracks, tau)
        xy = transform(xy, True, 90.0, (4.0, 4.0))
        inside = np.all((xy >= boundary[:, 0]) & (xy <= boundary[:, 1]), axis=1)
        assert sim.crowd.ids.tolist() == ids[inside].tolist(), k
        np.testing.assert_allclose(sim.crowd.xy, xy[inside], atol=CM)
        np.testing.assert_allclose(sim.crowd.xy, xy[inside], atol=1e-9)
        seen_ids.update(sim.crowd.ids.tolist())
        sim.advance({})
    # mirror + rotate 90 + offset maps (x, y) to (4 - y, 4 - x): every track comes in, ped 9
    # (id 1) only until it crosses y = -1
    assert seen_ids == {0, 1, 2, 3}


def test_a_person_leaving_the_boundary_leaves_the_run(tmp_path):
    s = resolve(load_scenario(tiny_scenario(tmp_path)))
    sim = Simulation(s)
    present = []
    for _ in range(20):
        present.append(1 in sim.crowd.ids.tolist())  # ped 9: x = 4 + 2.5 t, boundary x <= 5
        sim.advance({})
    # inside at t = 0, 0.1, ..., 0.4 (x = 5.0 is on the boundary), gone from t = 0.5
    assert present == [True] * 5 + [False] * 15


def test_a_changing_human_set_is_recorded_by_id(tmp_path):
    """states.csv lists exactly who is present at each step; contacts are judged by id."""
    s = resolve(load_scenario(tiny_scenario(tmp_path)))
    run_inprocess(s, tmp_path / "run", progress=False)
    with open(tmp_path / "run" / "states.csv") as f:
        rows = [r for r in csv.DictReader(f) if r["kind"] == "human"]
    by_step: dict[int, list[int]] = {}
    for r in rows:
        by_step.setdefault(int(r["step"]), []).append(int(r["id"]))
    tracks = read_tracks(TINY, 0.4)
    for step in range(s.steps + 1):
        ids, xy, _ = positions_at(tracks, step * s.dt)
        inside = (np.abs(xy - 2.0) <= 3.0).all(axis=1)
        assert by_step.get(step, []) == ids[inside].tolist(), step
    assert by_step[0] == [0, 1] and by_step[10] == [0, 2] and 30 not in by_step
    assert by_step[45] == [3]


def test_the_resolved_scenario_names_the_track_file_absolutely_and_reproduces_the_run(
        tmp_path, monkeypatch):
    s = resolve(load_scenario(tiny_scenario(tmp_path)))
    assert s.humans.tracks == str(tmp_path / "tiny.txt")
    run_inprocess(s, tmp_path / "a", progress=False)
    elsewhere = tmp_path / "elsewhere"
    elsewhere.mkdir()
    monkeypatch.chdir(elsewhere)  # the run folder's scenario.toml is read from another folder
    again = load_scenario(tmp_path / "a" / "scenario.toml")
    assert again.humans.tracks == str(tmp_path / "tiny.txt")
    run_inprocess(resolve(again), tmp_path / "b", progress=False)
    assert (tmp_path / "a" / "states.csv").read_bytes() == \
        (tmp_path / "b" / "states.csv").read_bytes()


def test_drawn_robot_starts_keep_clear_of_the_recorded_people(tmp_path):
    path = tiny_scenario(tmp_path)
    path.write_text(path.read_text().replace("count = 1\ninitial = [[4.0, 4.0]]", "count = 4"))
    s = resolve(load_scenario(path))
    _, xy, _ = positions_at(read_tracks(TINY, 0.4), 0.0)
    robots = np.array([r[:2] for r in s.robots.initial])
    gaps = np.linalg.norm(robots[:, None] - xy[None], axis=2)
    assert gaps.min() >= s.robots.start_clearance
    assert s.humans.initial == ()


@pytest.mark.parametrize("humans, key, message", [
    ({"tracks": '"missing.txt"'}, "humans.tracks", "cannot read the track file"),
    ({"tracks": '""'}, "humans.tracks", "must name a track file"),
    ({"offset": "[100.0, 0.0]"}, "humans.offset", "every recorded person lies outside"),
    ({"mirror": "true", "offset": "[-2.0, 0.0]"}, "humans.offset", "lies outside"),
    ({"start": 100.0}, "humans.start", "after the end of the recording"),
    ({"track_dt": -0.4}, "humans.track_dt", "must be a positive number"),
    ({"time_scale": 0}, "humans.time_scale", "must be a positive number"),
    ({"mirror": 1}, "humans.mirror", "must be true or false"),
    ({"model": '"ghosts"'}, "humans.model", "must be one of"),
    ({"initial": "[[1.0, 1.0, 0.0]]"}, "humans.initial", "not used by"),
])
def test_bad_replay_settings_name_the_key_and_the_file(tmp_path, humans, key, message):
    path = tiny_scenario(tmp_path, **humans)
    with pytest.raises(ScenarioError, match=message) as e:
        load_scenario(path)
    assert str(path) in str(e.value) and f"{key}:" in str(e.value)


def test_a_malformed_track_file_is_refused_naming_both_files(tmp_path):
    path = tiny_scenario(tmp_path)
    with open(tmp_path / "tiny.txt", "a") as f:
        f.write("160 7 2.4\n")
    with pytest.raises(ScenarioError, match="humans.tracks") as e:
        load_scenario(path)
    assert str(path) in str(e.value) and str(tmp_path / "tiny.txt") in str(e.value)
    assert f"line {len(TINY.read_text().splitlines()) + 1}" in str(e.value)


# -- the built-in scenes ---------------------------------------------------------------------


def _file_samples(path: Path, track_dt: float) -> dict[tuple[int, float], tuple[float, float]]:
    """{(ped, time): (x, y)} straight from a gzip track file, without the project's reader."""
    rows = [line.split() for line in gzip.open(path, "rt") if line.strip()]
    frames = sorted({float(r[0]) for r in rows})
    step = min(b - a for a, b in zip(frames, frames[1:], strict=False))
    return {(int(float(r[1])), round((float(r[0]) - frames[0]) / step * track_dt, 6)):
            (float(r[2]), float(r[3])) for r in rows}


@pytest.mark.parametrize("name", SCENES)
def test_a_shipped_scene_replays_its_file(name):
    """The scene loads on its own (its track file ships in the package), people are in it, and
    at every sample time the replayed people stand where the file says, to 1 cm."""
    s = resolve(with_overrides(load_scenario(name), duration=8.0))
    assert s.humans.model == "replay" and Path(s.humans.tracks).is_file()
    assert Path(s.humans.tracks).parent.name == "scenes"
    samples = _file_samples(Path(s.humans.tracks), s.humans.track_dt)
    tracks = {tr.id: tr.ped for tr in read_tracks(s.humans.tracks, s.humans.track_dt)}
    crowd = ReplayCrowd(s.humans, Environment.from_config(s.environment))
    checked = 0
    for k in range(s.steps + 1):
        tau = round(s.humans.start + k * s.dt, 6)
        for hid, xy in zip(crowd.ids, crowd.xy, strict=True):
            if (tracks[hid], tau) in samples:
                np.testing.assert_allclose(xy, samples[(tracks[hid], tau)], atol=CM)
                checked += 1
        crowd.step(s.dt)
    assert checked >= 5


def test_the_eth_scene_states_the_video_time_step():
    s = load_scenario("eth")
    assert s.humans.track_dt == pytest.approx(10 / 15)  # 10 frames of the 15 fps annotation
    assert all(load_scenario(n).humans.track_dt == 0.4 for n in SCENES if n != "eth")


# -- the social force model ------------------------------------------------------------------


def social(initial, *, circles=(), react=True, speed=1.3):
    env = Environment.from_config(EnvironmentConfig(
        boundary=((0.0, 0.0), (20.0, 0.0), (20.0, 10.0), (0.0, 10.0)), circles=circles))
    cfg = HumansConfig(model="social_force", count=len(initial), speed=speed,
                       initial=tuple(tuple(float(x) for x in r) for r in initial),
                       react_to_robots=react)
    return SocialForceCrowd(cfg, env, np.random.default_rng(0))


def test_two_people_walking_at_each_other_pass_without_contact():
    crowd = social([(4.0, 5.0, 0.0), (16.0, 5.0, math.pi)])
    crowd.send_to(0, (18.0, 5.0))
    crowd.send_to(1, (2.0, 5.0))
    closest, dodge = np.inf, 0.0
    for _ in range(100):
        crowd.step(0.1)
        closest = min(closest, np.hypot(*(crowd.xy[0] - crowd.xy[1])))
        dodge = max(dodge, abs(crowd.xy[0, 1] - 5.0))
    assert closest > 2 * crowd.radius + 0.1  # no contact, with room to spare
    assert 0.1 < dodge < 1.0  # they step aside, not far
    assert crowd.xy[0, 0] > 15.0 and crowd.xy[1, 0] < 5.0  # and get past each other


def test_a_person_goes_round_a_pillar_to_its_goal():
    crowd = social([(4.0, 5.05, 0.0)], circles=(Circle(center=(10.0, 5.0), radius=0.5),))
    crowd.send_to(0, (16.0, 5.0))
    gap, reached = np.inf, False
    for _ in range(200):
        crowd.step(0.1)
        gap = min(gap, np.hypot(*(crowd.xy[0] - [10.0, 5.0])) - 0.5 - crowd.radius)
        if np.hypot(*(crowd.xy[0] - [16.0, 5.0])) < 0.5:
            reached = True
            break
    assert reached
    assert gap > 0.05  # never touched the pillar


@pytest.mark.parametrize("react", [True, False])
def test_a_person_steps_round_a_standing_robot_only_when_it_reacts(react):
    crowd = social([(4.0, 5.0, 0.0)], react=react)
    crowd.send_to(0, (16.0, 5.0))
    robot = np.array([[10.0, 5.0]])
    closest, reached = np.inf, False
    for _ in range(150):
        crowd.step(0.1, robot)
        closest = min(closest, np.hypot(*(crowd.xy[0] - robot[0])))
        if np.hypot(*(crowd.xy[0] - [16.0, 5.0])) < 0.5:
            reached = True
            break
    contact = crowd.radius + 0.1  # robot radius 0.1 m
    if react:
        assert closest > contact + 0.1
    else:
        assert closest < 0.05  # walks straight through where the robot stands
    assert reached  # gets past it either way


def test_social_force_people_stay_in_the_free_space_and_walk_at_their_speed():
    s = resolve(with_overrides(load_scenario("crowd"), humans=9, duration=20.0, settings=[
        ("humans.model", "social_force")]))
    sim = Simulation(s)
    speeds = []
    for _ in range(s.steps):
        before = sim.crowd.xy.copy()
        sim.advance({})
        speeds.append(np.hypot(*(sim.crowd.xy - before).T) / s.dt)
        assert sim.env.inside_boundary(sim.crowd.xy).all()
        assert (sim.env.obstacle_distance(sim.crowd.xy) >= s.humans.radius - 1e-9).all()
    speeds = np.array(speeds[20:])  # after the start from rest
    assert speeds.max() <= 1.3 * s.humans.speed + 1e-9
    assert 0.5 * s.humans.speed < np.median(speeds) <= 1.05 * s.humans.speed


def test_every_model_is_deterministic_from_its_seed():
    for model in ("walkers", "social_force"):
        runs = []
        for seed in (3, 3, 4):
            s = resolve(with_overrides(load_scenario("crowd"), seed=seed, duration=3.0,
                                       settings=[("humans.model", model)]))
            sim = Simulation(s)
            for _ in range(s.steps):
                sim.advance({})
            runs.append(sim.crowd.xy.copy())
        np.testing.assert_array_equal(runs[0], runs[1])
        assert not np.allclose(runs[0], runs[2])


# -- every mode ------------------------------------------------------------------------------


def _scenario_for(model: str, tmp_path) -> Path:
    if model == "replay":
        s = resolve(with_overrides(load_scenario("zara2"), robots=2, duration=1.5))
    else:
        s = resolve(with_overrides(load_scenario("crowd"), seed=5, robots=2, humans=3,
                                   duration=1.5, settings=[("humans.model", model)]))
    path = tmp_path / f"{model}.toml"
    dump_scenario(s, path)
    return path


@pytest.mark.parametrize("model", ["replay", "social_force"])
def test_lockstep_equals_inprocess_byte_for_byte(tmp_path, model):
    """The walkers' equality is test_distributed.py's; these are the two new models'."""
    path = _scenario_for(model, tmp_path)
    s = load_scenario(path)
    run_inprocess(resolve(s), tmp_path / "inproc", progress=False)
    port = free_port()
    r = launch("run", path, "--run-id", f"humans-{model}", "--listen", endpoint(port),
               "--out", tmp_path / "dist", "--quiet")
    assert r.returncode == 0, r.stderr
    a = (tmp_path / "inproc" / "states.csv").read_bytes()
    assert a == (tmp_path / "dist" / "states.csv").read_bytes()
    assert b",human," in a  # people were in the run


def test_a_replay_runs_in_real_time(tmp_path):
    path = _scenario_for("replay", tmp_path)
    port = free_port()
    r = launch("run", path, "--realtime", "--run-id", "humans-rt", "--listen", endpoint(port),
               "--out", tmp_path / "rt", "--quiet")
    assert r.returncode == 0, r.stderr
    with open(tmp_path / "rt" / "states.csv") as f:
        humans = [r for r in csv.DictReader(f) if r["kind"] == "human"]
    assert len({r["id"] for r in humans}) >= 2
