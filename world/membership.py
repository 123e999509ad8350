"""Who is in the run: join reservations, the scenario's slots, and step 0 (docs/design.md §3).

A join query reserves an id and a start state; the robot enters the simulation when its
liveliness token appears.  A reservation whose token does not appear within
`JOIN_TOKEN_TIMEOUT` expires (counted as a drop), and its slot is free again.  While step 0
waits, a join without a pose takes the next free slot of the scenario; when every free slot is
reserved but not yet taken, it is told to ask again (`Busy`) rather than given an id beyond the
scenario's, so joins that never declare a token cannot push the real robots out of their slots.

A join as a given id (``world/join/<I>``, what robot I's own certificate may ask) gets that id
or a refusal: its slot and start state before step 0, a free pose after (also when it joins
again after being dropped).  Every reservation draws a fresh `ticket`, a secret of the
membership that only the robot learns (the query's reply goes to the querier alone); the world
keeps only commands that carry it (`tickets`).
"""

from __future__ import annotations

import bisect
import logging
import secrets
import threading
import time
from dataclasses import dataclass

import numpy as np

from hmpcc.contract import protocol as proto
from world.sim import Simulation

log = logging.getLogger("hmpcc.world")

JOIN_TOKEN_TIMEOUT = 10.0  # [s] a reserved id is released if its liveliness token never shows
MAX_PENDING = 64  # reservations waiting for their token at once (a flood of joins is refused)


class Busy(ValueError):
    """A join refused for now: ask again later."""


@dataclass(slots=True)
class _Pending:
    state: np.ndarray
    deadline: float  # time.monotonic()
    host: str
    ticket: int


class Membership:
    """Join bookkeeping of one run; `lock` guards it and the simulation's robots (the join
    callbacks run on Zenoh threads, the rest on the world's main loop)."""

    def __init__(self, sim: Simulation, drops: proto.DropCounter):
        self.sim = sim
        self.drops = drops
        self.count = sim.scenario.robots.count
        self.lock = threading.Lock()
        self.started = False
        self.free_slots = list(range(self.count))  # sorted
        self.pending: dict[int, _Pending] = {}
        # a robot entered at some point (its token came: a join that never declares one does
        # not count, or a flood of such joins could end the start wait)
        self.had_members = False
        self.tickets: dict[int, int] = {}  # robot in the simulation -> its membership's ticket

    def reserve(self, req: proto.JoinRequest, as_id: int | None = None
                ) -> tuple[int, np.ndarray, int]:
        """An id, a start state and a ticket for a join request (ValueError: refused, Busy: for
        now); `as_id`: that id or nothing."""
        with self.lock:
            self._expire(time.monotonic())
            if len(self.pending) >= MAX_PENDING:
                raise Busy(f"{len(self.pending)} joins wait for their liveliness token; "
                           "ask again later")
            if as_id is not None:
                rid, state = self._reserve_as(as_id, req)
            elif not self.started and req.at is None and self.free_slots:
                rid = self.free_slots.pop(0)
                state = self.sim.slot_state(rid)
            elif not self.started and req.at is None and self._slots_reserved():
                raise Busy("every free slot of the scenario is reserved by a robot whose "
                           "liveliness token has not appeared yet; ask again later")
            else:
                state = self.sim.free_pose(req.at)  # ValueError when blocked
                rid = self.sim.new_robot_id()
            ticket = secrets.randbits(63) or 1  # 0 means "no ticket"
            self.pending[rid] = _Pending(state, time.monotonic() + JOIN_TOKEN_TIMEOUT,
                                         req.host[:80], ticket)
            return rid, state, ticket

    def _reserve_as(self, rid: int, req: proto.JoinRequest) -> tuple[int, np.ndarray]:
        if rid in self.sim.robots or rid in self.pending:
            raise ValueError(f"robot {rid} is in the run already (or its join is pending)")
        if self.started:
            return rid, self.sim.free_pose(req.at)  # ValueError when blocked
        if rid >= self.count:
            raise Busy(f"robot {rid} is beyond the scenario's {self.count} slots: it joins "
                       "once step 0 has begun; ask again later")
        if rid not in self.free_slots:
            raise ValueError(f"slot {rid} is taken")
        self.free_slots.remove(rid)  # before step 0 a slot robot starts where the scenario says
        return rid, self.sim.slot_state(rid)

    def _slots_reserved(self) -> bool:
        return any(r < self.count for r in self.pending)

    def expire(self) -> None:
        """Release the reservations whose token never came (called by the main loop)."""
        with self.lock:
            self._expire(time.monotonic())

    def _expire(self, now: float) -> None:
        for rid, p in list(self.pending.items()):
            if now > p.deadline:
                del self.pending[rid]
                log.warning("robot %d (host %r): no liveliness token within %.0f s of its "
                            "join; the reservation is released", rid, p.host, JOIN_TOKEN_TIMEOUT)
                self.drops.drop("join: no liveliness token followed (reservation expired)")
                if rid < self.count and not self.started:
                    self.free_slot(rid)

    def free_slot(self, rid: int) -> None:
        """A scenario slot is free again (call with the lock held)."""
        if rid not in self.free_slots:
            bisect.insort(self.free_slots, rid)

    def arrived(self, rid: int) -> bool:
        """A robot's token appeared: it enters the simulation if it had a reservation.  False
        for a token the world has no reservation for (expired, or a robot it dropped)."""
        with self.lock:
            p = self.pending.pop(rid, None)
            if rid in self.sim.robots:
                return True
            if p is None:
                return False
            self.sim.add_robot(rid, p.state)
            self.tickets[rid] = p.ticket
            self.had_members = True
            return True

    def ticket(self, rid: int) -> int | None:
        """The ticket of robot `rid`'s membership (None: not in the run)."""
        with self.lock:
            return self.tickets.get(rid) if rid in self.sim.robots else None

    def all_gone(self) -> bool:
        """Before step 0: some robot had entered, and none is in or reserved now."""
        with self.lock:
            return self.had_members and not self.pending and not self.sim.robots

    def start_if_complete(self) -> bool:
        """Step 0 begins once every slot of the scenario is in the simulation."""
        with self.lock:
            if all(r in self.sim.robots for r in range(self.count)):
                self.started = True
            return self.started

    def missing_slots(self) -> str:
        """Why step 0 has not come, slot by slot (for the start-timeout error)."""
        with self.lock:
            joined = sum(1 for r in range(self.count) if r in self.sim.robots)
            parts = [f"{joined} of {self.count} robots joined"]
            reserved = sorted(r for r in self.pending if r < self.count)
            if reserved:
                parts.append(f"{_robots(reserved)} joining (given an id, not yet seen alive)")
            if self.free_slots:
                parts.append(f"{_robots(self.free_slots)} not started: no robot process has "
                             "asked to join for")
                parts[-1] += " them" if len(self.free_slots) > 1 else " it"
            extra = sorted(r for r in self.sim.robots if r >= self.count)
            if extra:
                parts.append(f"robots {_ranges(extra)} joined beyond the scenario's slots")
            return "; ".join(parts)


def _robots(ids) -> str:
    """ "robot 3" or "robots 0-2, 5"."""
    ids = sorted(ids)
    return f"robot{'s' if len(ids) > 1 else ''} {_ranges(ids)}"


def _ranges(ids) -> str:
    """Sorted ids as ranges: [0, 1, 2, 5] -> "0-2, 5"."""
    runs: list[list[int]] = []
    for i in ids:
        if runs and i == runs[-1][1] + 1:
            runs[-1][1] = i
        else:
            runs.append([i, i])
    return ", ".join(f"{a}" if a == b else f"{a}-{b}" for a, b in runs)
