"""The view (live and replay) in a real headless browser, MCAP recordings, animations.

The page tests load the page in headless Chromium, freeze it (or seek it) through the page's
`window.hmpccView`, take a screenshot, and check from the pixels that every robot and human is
drawn, in its colour, where states.csv puts it at the step the page says it shows (the page
also reports its world -> pixel transform).  Without Chromium they skip, unless
HMPCC_REQUIRE_BROWSER=1 (CI), where they fail.
"""

from __future__ import annotations

import json
import os
import re
import signal
import subprocess
import sys
import time
from pathlib import Path

import numpy as np
import pytest

from hmpcc_launch.view.palette import HUMAN, rgb, robot_color
from hmpcc_launch.view.runfolder import load_run_folder
from hmpcc_launch.view.scene import Agents, EventTracker, FrameBuilder, scene_map_from_scenario
from tests.browser_util import Browser, find_chromium
from tests.distributed_util import LAUNCH, ROOT, endpoint, free_port, launch, launch_bg

pytest.importorskip("mcap")

COLOR_TOL = 12  # [0..255] per channel, at the centre of a marker
ISOLATION_PX = 30  # agents closer than this to another are not checked (labels, overlaps)


@pytest.fixture(scope="module")
def browser():
    if find_chromium() is None:
        if os.environ.get("HMPCC_REQUIRE_BROWSER") == "1":
            pytest.fail("HMPCC_REQUIRE_BROWSER=1 but no chromium on PATH")
        pytest.skip("no chromium (apt-get install chromium)")
    with Browser(1280, 720) as b:
        yield b


class ViewProcess:
    """`launch.py view ...` in the background; its URL read from its first line."""

    def __init__(self, args, log: Path):
        self.log = log
        self._f = open(log, "wb")
        self.proc = subprocess.Popen([sys.executable, LAUNCH, "view", "--no-browser",
                                      "--port", "0", *map(str, args)], cwd=ROOT,
                                     stdout=self._f, stderr=subprocess.STDOUT)

    def url(self, timeout: float = 60.0) -> str:
        deadline = time.monotonic() + timeout
        while time.monotonic() < deadline:
            m = re.search(r"http://127\.0\.0\.1:\d+/\S*", self.log.read_text())
            if m:
                return m.group(0)
            if self.proc.poll() is not None:
                break
            time.sleep(0.1)
        raise AssertionError(f"view printed no URL: {self.log.read_text()}")

    def stop(self) -> int:
        if self.proc.poll() is None:
            self.proc.send_signal(signal.SIGTERM)
        try:
            code = self.proc.wait(20)
        except subprocess.TimeoutExpired:
            self.proc.kill()
            code = self.proc.wait()
        self._f.close()
        return code


def pixel(shown: dict, xy) -> tuple[int, int]:
    """(column, row) of a world point [m] in the screenshot."""
    return (int(round(shown["ox"] + shown["scale"] * xy[0])),
            int(round(shown["oy"] - shown["scale"] * xy[1])))


def assert_agents_drawn(img: np.ndarray, shown: dict, run, step: int) -> int:
    """Every isolated robot and human of states.csv at ``step`` is a disk of its colour at its
    place in the screenshot; returns how many were checked."""
    robots, humans = run.agents(step, "robot"), run.agents(step, "human")
    agents = [(robot_color(i), xy) for i, xy in zip(robots.ids, robots.xy, strict=True)]
    agents += [(HUMAN, xy) for xy in humans.xy]
    assert len(agents) == shown["robots"] + shown["humans"]
    where = np.array([pixel(shown, xy) for _, xy in agents], float)
    checked = 0
    for k, (color, _) in enumerate(agents):
        d = np.hypot(*(where - where[k]).T)
        d[k] = np.inf
        if d.min() < ISOLATION_PX:
            continue
        c, r = map(int, where[k])
        patch = img[r - 2:r + 3, c - 2:c + 3].astype(int)  # 5 x 5 px at the centre
        err = np.abs(patch - np.array(rgb(color))).max()
        assert err <= COLOR_TOL, f"agent {k} ({color}) at px {(c, r)}: off by {err}"
        checked += 1
    return checked


def read_topic(path: Path, topic: str) -> list[dict]:
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        return [json.loads(m.data) for _, _, m in make_reader(f).iter_messages(topics=[topic])]


def assert_states_equal(mcap_path: Path, run, expect_all: bool) -> int:
    """/states of the file holds exactly the positions of states.csv; steps compared."""
    msgs = read_topic(mcap_path, "/states")
    for msg in msgs:
        for kind in ("robot", "human"):
            a = run.agents(msg["step"], kind)
            rows = msg[kind + "s"]
            assert [r["id"] for r in rows] == a.ids.tolist()
            got = np.array([[r["x"], r["y"], r["theta"]] for r in rows]).reshape(-1, 3)
            want = np.column_stack([a.xy, a.theta])
            assert np.array_equal(got, want), f"step {msg['step']} {kind}s differ"
    steps = [m["step"] for m in msgs]
    assert steps == sorted(set(steps))
    if expect_all:
        assert steps == run.steps
    return len(steps)


# -- a run folder: replay, MCAP (in-process --mcap), animation ----------------------------------


@pytest.fixture(scope="module")
def run_dir(tmp_path_factory) -> Path:
    out = tmp_path_factory.mktemp("view") / "run"
    r = launch("run", "--inprocess", "--duration", "3", "--mcap", "--quiet", "--out", out,
               timeout=120)
    assert r.returncode == 0, r.stderr
    return out


def test_mcap_of_an_inprocess_run_holds_the_run_folder(run_dir):
    path = run_dir / "run.mcap"
    run = load_run_folder(run_dir)
    assert assert_states_equal(path, run, expect_all=True) == 31
    from mcap.reader import make_reader

    with open(path, "rb") as f:
        summary = make_reader(f).get_summary()
    schemas = {s.name: s.encoding for s in summary.schemas.values()}
    assert schemas["foxglove.SceneUpdate"] == "jsonschema"
    assert schemas["foxglove.Log"] == "jsonschema"
    assert {c.message_encoding for c in summary.channels.values()} == {"json"}
    metrics = read_topic(path, "/metrics")
    assert [m["H"] for m in metrics] == run.metrics["H"].tolist()
    assert [m["E"] for m in metrics] == run.metrics["E"].tolist()
    for m in read_topic(path, "/plans"):  # plans.csv, point for point
        want = run.plans_at(m["step"])
        assert [p["robot"] for p in m["plans"]] == sorted(want)
        for p in m["plans"]:
            got = np.array([[q["x"], q["y"]] for q in p["points"]])
            assert np.array_equal(got, want[p["robot"]])
    preds = read_topic(path, "/predictions")
    n_rows = sum(len(p["horizon"]) for m in preds for p in m["predictions"])
    assert n_rows == len(run.predictions["step"])
    scene = read_topic(path, "/scene")[17]  # robots drawn where they are
    robots = run.agents(17, "robot")
    for rid, xy in zip(robots.ids, robots.xy, strict=True):
        ent = next(e for e in scene["entities"] if e["id"] == f"robot/{rid}")
        pos = ent["cylinders"][0]["pose"]["position"]
        assert (pos["x"], pos["y"]) == (xy[0], xy[1])
        assert ent["lines"], "the robot's cell is drawn"


def test_replay_page_draws_the_run_folder(run_dir, browser, tmp_path):
    view = ViewProcess([run_dir], tmp_path / "view.log")
    try:
        browser.goto(view.url())
        browser.wait_for("window.hmpccView && hmpccView.shown()")
        shown = browser.evaluate("hmpccView.seek(17)")
        assert shown["step"] == 17
        img = browser.screenshot()
        run = load_run_folder(run_dir)
        assert assert_agents_drawn(img, shown, run, 17) >= 4
        frame = browser.evaluate("hmpccView.frame()")
        assert all(r["plan"] and r["cell"] for r in frame["robots"])  # plans, cells drawn
        assert "REPLAY" in browser.evaluate("document.getElementById('status').textContent")
        browser.evaluate("document.getElementById('play').click()")  # play goes on
        browser.wait_for("hmpccView.shown().step > 17")
    finally:
        assert view.stop() == 0


def test_view_refuses_a_folder_that_is_not_a_run(tmp_path):
    r = launch("view", tmp_path, "--no-browser", "--port", "0", timeout=60)
    assert r.returncode == 2
    assert "not a run folder" in r.stderr


def test_animation_is_slide_sized_with_every_robot_colour(run_dir, tmp_path):
    pytest.importorskip("matplotlib")
    from PIL import Image

    from hmpcc_launch.view.stills import render_animation

    gif = render_animation(run_dir, tmp_path / "run.gif", max_frames=2)
    im = Image.open(gif)
    assert im.size == (1280, 720)
    assert im.n_frames == 3  # steps 0, 16 and the last, 30
    im.seek(im.n_frames - 1)
    last = np.asarray(im.convert("RGB")).reshape(-1, 3)
    for rid in range(4):  # each robot in its own colour (marker, plan, legend), exactly
        assert (np.abs(last - rgb(robot_color(rid))).max(axis=1) == 0).sum() > 50
    assert (np.abs(last - rgb(HUMAN)).max(axis=1) == 0).sum() > 50
    try:
        import imageio_ffmpeg
    except ImportError:
        return  # MP4 where imageio-ffmpeg is installed (the extra 'view')
    mp4 = render_animation(run_dir, tmp_path / "run.mp4", max_frames=2)
    reader = imageio_ffmpeg.read_frames(str(mp4))
    meta = next(reader)
    assert tuple(meta["size"]) == (1280, 720)
    assert sum(1 for _ in reader) == 3


# -- a live, distributed run: view, record, --mcap --------------------------------------------


@pytest.fixture(scope="module")
def live(tmp_path_factory):
    tmp = tmp_path_factory.mktemp("live")
    ep = endpoint(free_port())
    run_id = f"view-test-{os.getpid()}"
    run = launch_bg("run", "--robots", "3", "--humans", "2", "--duration", "8", "--realtime",
                    "--mcap", "--listen", ep, "--run-id", run_id, "--out", tmp / "run", "--quiet")
    view = ViewProcess(["--connect", ep, "--run-id", run_id], tmp / "view.log")
    record = launch_bg("record", tmp / "live.mcap", "--connect", ep, "--run-id", run_id,
                       "--wait", "60")
    state = {"tmp": tmp, "run": run, "view": view, "record": record}
    yield state
    view.stop()
    for p in (run, record):
        try:
            p.communicate(timeout=120)
        except subprocess.TimeoutExpired:
            p.proc.kill()
            p.communicate()


def _finished(live) -> None:
    if "out" not in live:
        out, err = live["run"].communicate(timeout=120)
        assert live["run"].returncode == 0, err
        live["out"] = live["tmp"] / "run"


def test_live_page_draws_the_run(live, browser):
    browser.goto(live["view"].url())
    browser.wait_for("window.hmpccView && hmpccView.shown() && hmpccView.shown().step >= 5",
                     timeout=90)
    shown = browser.evaluate("hmpccView.freeze()")
    img = browser.screenshot()
    frame = browser.evaluate("hmpccView.frame()")
    assert frame["step"] == shown["step"]
    assert len(frame["robots"]) == 3 and all(r["cell"] for r in frame["robots"])
    assert browser.evaluate("hmpccView.info().mode") == "live"
    _finished(live)
    run = load_run_folder(live["out"])
    assert shown["step"] < run.steps[-1], "the page showed the run while it ran"
    assert assert_agents_drawn(img, shown, run, shown["step"]) >= 3


def test_record_of_a_live_run_holds_its_states(live):
    _finished(live)
    out, err = live["record"].communicate(timeout=60)
    assert live["record"].returncode == 0, err
    assert "recorded" in out
    run = load_run_folder(live["out"])
    path = live["tmp"] / "live.mcap"
    assert assert_states_equal(path, run, expect_all=False) >= 0.9 * len(run.steps)
    # in real time a late command is not in plans.csv, but every plan there is in the file
    got = {m["step"]: {p["robot"]: p["points"] for p in m["plans"]}
           for m in read_topic(path, "/plans")}
    n = 0
    for step in run.steps:
        for rid, plan in run.plans_at(step).items():
            if step in got:
                pts = np.array([[q["x"], q["y"]] for q in got[step][rid]])
                assert np.array_equal(pts, plan)
                n += 1
    assert n > 0


def test_mcap_of_a_distributed_run_holds_the_run_folder(live):
    _finished(live)
    run = load_run_folder(live["out"])
    assert assert_states_equal(live["out"] / "run.mcap", run, expect_all=True) == len(run.steps)


# -- pure parts ------------------------------------------------------------------------------


def test_robot_colours_are_distinct_and_stable():
    colors = [robot_color(i) for i in range(50)]
    assert len(set(colors)) == 50
    assert colors == [robot_color(i) for i in range(50)]
    assert HUMAN not in colors


def test_events_mark_joins_leaves_intrusions_and_contacts(run_dir):
    m = scene_map_from_scenario(load_run_folder(run_dir).scenario)
    fb, tracker = FrameBuilder(m), EventTracker()
    human = Agents(np.array([7]), np.array([[0.0, 0.0]]), np.zeros(1))

    def step(k, ids, xy, failures=()):
        robots = Agents(np.array(ids), np.array(xy, float).reshape(-1, 2), np.zeros(len(ids)))
        return tracker.update(k, 0.1 * k, robots, fb.intrusions(robots, human), failures)

    assert step(0, [0, 1], [[3.0, 3.0], [-3.0, 3.0]]) == []
    ev = step(1, [0, 2], [[0.3, 0.0], [-3.0, -3.0]],
              [{"step": 1, "robot": 0, "kind": "human", "other": 7}])
    assert [(e["kind"], e["robot"], e["what"]) for e in ev] == [
        ("join", 2, ""), ("leave", 1, ""), ("intrusion", 0, "human 7"),
        ("contact", 0, "human 7")]
    assert ev[3]["x"] == 0.3  # where it happened
    assert step(2, [0, 2], [[0.3, 0.0], [-3.0, -3.0]],
                [{"step": 1, "robot": 0, "kind": "human", "other": 7}]) == []  # goes on: no news
