"""Why did a robot touch a person? Replay one episode and print the steps before each contact.

Runs a scenario with `launch.py run --inprocess`'s own loop (`run_inprocess`, watched by an
observer: the contacts are those of the run's summary.json) and, for
every robot-human contact (with ``--intrusions``: every first entry inside D_s as well),
prints one line of what the robot knew: how long it had sensed the person without a break,
where its commands came from over the last second, who moved into whom; then, step by step
over the last ``--steps`` steps, the robot's state and command (its source: ``solve`` the MPC's
first solve, ``escape`` a solve from one of the safety stage's escape seeds, ``manoeuvre`` or
``fallback``) and the person's true position and velocity, whether the robot sensed it, and the
velocity its predictor gave it.

    python benchmarks/trace_contacts.py crowd --seed 49 --humans 9 \
        --set sensing.noise=0.05 --set sensing.occlusion=true          # set C, one episode
    python benchmarks/trace_contacts.py crowd --seed 1 --humans 9 --alpha 0.01 --intrusions
    python benchmarks/trace_contacts.py my_scenario.toml --steps 30 --json events.json
    python benchmarks/trace_contacts.py crowd --seed 35 --near 2   # and who else was near
"""

from __future__ import annotations

import argparse
import collections
import json
import logging
import sys
from dataclasses import dataclass, field
from pathlib import Path

import numpy as np

ROOT = Path(__file__).resolve().parent.parent
if str(ROOT) not in sys.path:
    sys.path.insert(0, str(ROOT))

from hmpcc.model.tolerances import SAFETY_TOLERANCE  # noqa: E402
from world.contacts import Entries, pair_distances  # noqa: E402

RECENT = 1.0  # [s] the window whose command sources the summary line counts


@dataclass
class Event:
    """One contact (``kind`` "contact") or first entry inside D_s ("intrusion") of a robot
    and a person at ``step`` (the recorded step of states.csv), with what the robot knew."""

    kind: str
    step: int
    robot: int
    human: int
    distance: float
    by: str | None  # the contact's who-moved-into-whom (summary.json contacts), None: intrusion
    sensed_for: float  # [s] the robot had sensed the person without a break for this long
    first_sensed: float | None  # [s] the run time at which the robot first sensed the person
    sources: dict  # command sources over the last RECENT seconds
    rows: list = field(default_factory=list)  # the steps before, oldest first (`_Tracer`)
    # with `near`: per other person within that distance of the robot at some step before,
    # [the steps it was that near, of them sensed]
    others: dict = field(default_factory=dict)


class _Tracer:
    """An observer of `run_inprocess`: per robot, the last ``steps`` control steps; per (robot,
    person), the sensing history; and the events, each with the steps before it."""

    def __init__(self, steps: int, dt: float, limit: float, intrusions: bool,
                 near: float | None = None):
        self.dt = dt
        self.near = near  # [m] also keep the other people this close to the robot
        self.limit = limit  # [m] closer than this is inside D_s (the recorder's tolerance)
        self.intrusions = intrusions
        self.rows: dict[int, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=steps))
        self.sources: dict[int, collections.deque] = collections.defaultdict(
            lambda: collections.deque(maxlen=max(1, int(round(RECENT / dt)))))
        self.first: dict[tuple[int, int], int] = {}
        self.run_start: dict[tuple[int, int], int] = {}  # the step an unbroken run began
        self.events: list[Event] = []
        self._last_xy: dict[int, np.ndarray] = {}  # the crowd at the step before
        self._inside = Entries(limit)  # the pairs inside D_s
        self._contacts_seen = 0

    def __call__(self, s) -> None:
        """One step of the run (`hmpcc_launch.inprocess.Stepped`)."""
        v = np.array([(p - self._last_xy.get(h, p)) / self.dt
                      for h, p in zip(s.crowd_ids.tolist(), s.crowd_xy, strict=True)])
        self._last_xy = dict(zip(s.crowd_ids.tolist(), s.crowd_xy, strict=True))
        self._control_step(s.step, s.views, s.commands, s.robots, s.crowd_ids, s.crowd_xy,
                           v.reshape(-1, 2))
        sim = s.sim
        log = s.recorder.safety.contact_log.contacts
        for c in log[self._contacts_seen:]:
            d = _distance(sim, c["robot"], c["human"])
            self.events.append(self._event("contact", c["step"], c["robot"], c["human"], d,
                                           c["by"]))
        self._contacts_seen = len(log)
        if not self.intrusions:
            return
        rids = list(sim.robots)
        d = pair_distances([sim.robots[r][:2] for r in rids], sim.crowd.xy)
        column = {h: j for j, h in enumerate(sim.crowd.ids.tolist())}
        for rid, hid in self._inside.update(rids, sim.crowd.ids, d):
            self.events.append(self._event("intrusion", sim.step, rid, hid,
                                           float(d[rids.index(rid), column[hid]]), None))

    def _control_step(self, step: int, views: dict, commands: dict, robots: dict,
                      human_ids: np.ndarray, human_xy: np.ndarray, human_v: np.ndarray) -> None:
        for rid, view in views.items():
            seen = set(view.human_ids.tolist())
            for hid in seen:
                key = (rid, hid)
                self.first.setdefault(key, step)
                if key not in self.run_start:
                    self.run_start[key] = step
            for key in [k for k in self.run_start if k[0] == rid and k[1] not in seen]:
                del self.run_start[key]
            cmd = commands[rid]
            self.sources[rid].append(cmd.stats.source)
            ids = cmd.prediction_ids.tolist()
            people = {}
            for hid, xy, v in zip(human_ids.tolist(), human_xy, human_v, strict=True):
                pred = None
                if hid in ids:
                    m = cmd.prediction_means[ids.index(hid)]
                    if len(m) > 1:
                        pred = ((m[1] - m[0]) / self.dt).round(3).tolist()
                people[hid] = {"xy": np.round(xy, 3).tolist(), "v": np.round(v, 3).tolist(),
                               "sensed": hid in seen, "predicted_v": pred}
            self.rows[rid].append({"step": step, "state": np.round(robots[rid], 3).tolist(),
                                   "source": cmd.stats.source, "status": cmd.stats.status,
                                   "u": np.round(cmd.u, 3).tolist(), "people": people})

    def _event(self, kind: str, step: int, rid: int, hid: int, distance: float,
               by: str | None) -> Event:
        start = self.run_start.get((rid, hid))
        first = self.first.get((rid, hid))
        # the views were of step - 1 (the contact is judged on the states after its commands)
        sensed_for = 0.0 if start is None else (step - start) * self.dt
        rows, others = [], {}
        for r in self.rows[rid]:
            people = {hid: r["people"].get(hid)}
            for other, p in r["people"].items():
                if (self.near is not None and other != hid
                        and np.hypot(*np.subtract(p["xy"], r["state"][:2])) < self.near):
                    people[other] = p
                    seen = others.setdefault(other, [0, 0])
                    seen[0] += 1
                    seen[1] += bool(p["sensed"])
            rows.append(dict(r, people=people))
        return Event(kind, step, rid, hid, distance, by, round(sensed_for, 3),
                     None if first is None else round(first * self.dt, 3),
                     dict(collections.Counter(self.sources[rid])), rows, others)


def trace(scenario, steps: int = 15, intrusions: bool = False,
          near: float | None = None) -> list[Event]:
    """The contacts (and with ``intrusions`` the first entries inside D_s) of one run of a
    resolved scenario, each with the robot's last ``steps`` control steps (with ``near`` [m],
    also the other people that came that close to the robot then): the run is
    `run_inprocess`'s own (a controller that raises gets the stop input and the run goes on)."""
    from hmpcc_launch.inprocess import run_inprocess

    tracer = _Tracer(steps, scenario.dt,
                     scenario.controller.safety_distance - SAFETY_TOLERANCE, intrusions, near)
    run_inprocess(scenario, None, progress=False, keep_going=True, observe=tracer)
    events = sorted(tracer.events, key=lambda e: (e.step, e.kind != "intrusion", e.robot,
                                                  e.human))
    return events


def _distance(sim, rid: int, hid: int) -> float:
    ids = sim.crowd.ids.tolist()
    if rid not in sim.robots or hid not in ids:
        return float("nan")
    return float(np.hypot(*(sim.crowd.xy[ids.index(hid)] - sim.robots[rid][:2])))


def format_event(e: Event, dt: float) -> str:
    """The event's summary line and its table of the steps before."""
    by = f", by {e.by}" if e.by else ""
    first = "never" if e.first_sensed is None else f"first at {e.first_sensed:.1f} s"
    sources = ", ".join(f"{k} {n}" for k, n in sorted(e.sources.items()))
    lines = [f"step {e.step} ({e.step * dt:.1f} s): robot {e.robot} {e.kind} with person "
             f"{e.human} at {e.distance:.2f} m{by}; sensed without a break for "
             f"{e.sensed_for:.1f} s ({first}); commands over the last {RECENT:g} s: {sources}",
             "   step | robot state (x, y, ...)     | source    | u              | person x, y    "
             "| v            | sensed | predicted v"]
    if e.others:
        lines.insert(1, "   others near: " + ", ".join(
            f"person {h} near on {n} steps, sensed on {k}"
            for h, (n, k) in sorted(e.others.items())))
    for r in e.rows:
        p = r["people"].get(e.human)
        state = " ".join(f"{x:+6.2f}" for x in r["state"])
        source = ("escape" if r["source"] == "solve" and "(escape)" in r["status"]
                  else r["source"])  # a solve from one of the safety stage's escape seeds
        head = (f"  {r['step']:5d} | {state:27s} | {source:9s} | "
                f"{np.array2string(np.array(r['u']), precision=2):14s}")
        if p is None:
            lines.append(head + " | (not in the run)")
            continue
        pred = "-" if p["predicted_v"] is None else "{:+.2f} {:+.2f}".format(*p["predicted_v"])
        lines.append(head + f" | {p['xy'][0]:6.2f} {p['xy'][1]:6.2f} | {p['v'][0]:+.2f} "
                     f"{p['v'][1]:+.2f}  | {'yes' if p['sensed'] else 'no':6s} | {pred}")
    return "\n".join(lines)


def main(argv=None) -> int:
    ap = argparse.ArgumentParser(description=__doc__.split("\n")[0])
    ap.add_argument("scenario", nargs="?", default="crowd",
                    help="built-in name or TOML path (default: crowd)")
    ap.add_argument("--seed", type=int)
    ap.add_argument("--humans", type=int)
    ap.add_argument("--controller")
    ap.add_argument("--alpha", type=float, help="controller.alpha")
    ap.add_argument("--set", action="append", default=[], metavar="KEY=VALUE",
                    help="a scenario field, as `launch.py run --set` (repeatable)")
    ap.add_argument("--steps", type=int, default=15, help="steps printed before each event")
    ap.add_argument("--intrusions", action="store_true",
                    help="also every first entry inside D_s")
    ap.add_argument("--near", type=float, metavar="M",
                    help="also show the other people within M m of the robot in those steps")
    ap.add_argument("--json", type=Path, help="write the events to this file")
    a = ap.parse_args(argv)
    logging.disable(logging.WARNING)
    from hmpcc.contract.scenario import load_scenario, parse_setting, resolve, with_overrides

    settings = [parse_setting(x) for x in a.set]
    if a.alpha is not None:
        settings.append(("controller.alpha", a.alpha))
    s = resolve(with_overrides(load_scenario(a.scenario), seed=a.seed, humans=a.humans,
                               controller=a.controller, settings=tuple(settings)))
    events = trace(s, a.steps, a.intrusions, a.near)
    for e in events:
        print(format_event(e, s.dt), end="\n\n")
    print(f"{sum(e.kind == 'contact' for e in events)} contacts, "
          f"{sum(e.kind == 'intrusion' for e in events)} entries inside D_s")
    if a.json:
        a.json.write_text(json.dumps([e.__dict__ for e in events], indent=1))
    return 0


if __name__ == "__main__":
    sys.exit(main())
