"""Who moved into whom, and how close the robots keep to people (docs/design.md §7, §8).

From ground truth, step by step: every robot-human contact episode (robot centre closer than
robot + human radius; one entry when it begins, as a failure is) with `by`: ``"robot"`` when
the robot's displacement over the `WINDOW` before (or since the person appeared, if later) had
a component toward the person of more than `APPROACH_TOL`, else ``"human"`` (the person walked
into it, or appeared there: a robot standing, backing off or moving aside), and `present_for`:
how long [s] the person had been in the run when the contact began (a recorded track can begin
beside a robot, leaving it no time to react).  And the proxemic shares: the share of robot-steps
with a person's centre within `INTIMATE` and within `PERSONAL` of the robot's centre (Hall's
intimate and personal zones, as HuNavSim reports them).
"""

from __future__ import annotations

from collections import deque

import numpy as np

WINDOW = 0.5  # [s] of motion looked at before a contact
# [m] a robot that closed in by less than this over the window stood still (the solver's and
# a unicycle's turn-in-place jitter are far below it; a robot driving at 2 cm/s is above it)
APPROACH_TOL = 0.01
INTIMATE = 0.45  # [m] centre distances of the proxemic shares
PERSONAL = 1.2


class Entries:
    """The (robot, human) pairs closer than ``limit`` [m], step by step, and which of them have
    just come that close: a contact (the radii's sum) or an entry inside D_s begins there."""

    def __init__(self, limit: float):
        self.limit = float(limit)
        self.inside: set[tuple[int, int]] = set()

    def update(self, robot_ids, human_ids, distances: np.ndarray) -> list[tuple[int, int]]:
        """``distances`` (N, H) [m] between the robots ``robot_ids`` (N,) and the humans
        ``human_ids`` (H,) at one step; the pairs that were not this close at the step before,
        sorted (`inside` holds every pair this close now)."""
        now = {(int(robot_ids[i]), int(human_ids[j]))
               for i, j in zip(*np.nonzero(np.asarray(distances) < self.limit), strict=True)}
        new = sorted(now - self.inside)
        self.inside = now
        return new


def pair_distances(robot_xy, human_xy) -> np.ndarray:
    """(N, H) [m] between robot positions (N, 2) and human positions (H, 2)."""
    robot_xy = np.asarray(robot_xy, float).reshape(-1, 2)
    human_xy = np.asarray(human_xy, float).reshape(-1, 2)
    return np.hypot(*(robot_xy[:, None] - human_xy[None]).transpose(2, 0, 1))


class ContactLog:
    """Contacts with `by`, and proxemic shares, of one run; `update` once per recorded step."""

    def __init__(self, robot_radius: float, human_radius: float, dt: float):
        self.reach = float(robot_radius) + float(human_radius)
        self.dt = float(dt)
        self.window = max(1, int(round(WINDOW / self.dt)))
        self.contacts: list[dict] = []
        self.robot_steps = 0
        self.intimate_steps = 0
        self.personal_steps = 0
        self._history: deque = deque(maxlen=self.window + 1)  # (robots {id: xy}, humans)
        self._touching = Entries(self.reach)
        self._arrived: dict[int, int] = {}  # human id -> the first step it was in the run

    def update(self, step: int, robot_ids, robot_xy, human_ids, human_xy,
               distances: np.ndarray | None = None) -> set[tuple[int, int]]:
        """robot_xy (N, 2), human_xy (H, 2) [m]; `distances` (N, H) [m] if already computed.
        Returns the (robot, human) pairs in contact at this step."""
        robot_xy = np.asarray(robot_xy, float).reshape(-1, 2)
        human_xy = np.asarray(human_xy, float).reshape(-1, 2)
        if distances is None:
            distances = pair_distances(robot_xy, human_xy)
        robots = {int(r): xy for r, xy in zip(robot_ids, robot_xy, strict=True)}
        humans = {int(h): xy for h, xy in zip(human_ids, human_xy, strict=True)}
        for hid in humans:
            self._arrived.setdefault(hid, int(step))
        self._history.append((robots, humans))
        self.robot_steps += len(robot_xy)
        if distances.size:
            nearest = distances.min(axis=1)
            self.intimate_steps += int(np.sum(nearest < INTIMATE))
            self.personal_steps += int(np.sum(nearest < PERSONAL))
        for rid, hid in self._touching.update(robot_ids, human_ids, distances):
            self.contacts.append(self._classify(step, rid, hid))
        return self._touching.inside

    def _classify(self, step: int, rid: int, hid: int) -> dict:
        robot_now, human_now = self._history[-1][0][rid], self._history[-1][1][hid]
        # the oldest step of the window at which both were there: a person who arrived later
        # (a recorded track that begins beside the robot) is measured from where it appeared,
        # and a robot cannot have moved into someone before they were there
        robot_then, human_then = next((r[rid], h[hid]) for r, h in self._history
                                      if rid in r and hid in h)
        gap = human_now - robot_now
        toward = gap / max(float(np.hypot(*gap)), 1e-12)  # unit vector robot -> person
        robot_approach = float((robot_now - robot_then) @ toward)
        human_approach = float((human_then - human_now) @ toward)
        return {"step": int(step), "robot": rid, "human": hid,
                "by": "robot" if robot_approach > APPROACH_TOL else "human",
                "robot_approach": robot_approach, "human_approach": human_approach,
                "present_for": (int(step) - self._arrived[hid]) * self.dt}

    def proxemics(self) -> dict:
        """Shares of robot-time with a person within INTIMATE and within PERSONAL [m]."""
        n = max(self.robot_steps, 1)
        return {"intimate": self.intimate_steps / n, "personal": self.personal_steps / n,
                "intimate_range": INTIMATE, "personal_range": PERSONAL,
                "robot_steps": self.robot_steps}
