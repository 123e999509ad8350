"""A run's summary as a person reads it (`print_summary`): each number with what it means, its
unit, its range and which way is better, in one short line (docs/design.md §7)."""

from __future__ import annotations

import sys

# what each final number means, printed after it (docs/design.md §7)
MEANING = {
    "H": "coverage cost [m²]: minus the density-weighted squared distance to the nearest "
         "robot, ≤ 0, closer to 0 is better",
    "Hr": "the same with distances capped at R/2, as the controllers optimize it [m²], "
          "−(R/2)²..0, closer to 0 is better",
    "E": "share of the density inside the robots' cells, 0..1, higher is better",
}
SAFETY = "success: no contact; safe: also never within D_s of a human or an obstacle"


def _fmt(x, digits: int = 3) -> str:
    return "-" if x is None else f"{x:.{digits}f}"


def _count(n: int, what: str) -> str:
    return f"{n} {what}" + ("" if n == 1 else "s")


def _header(summary: dict) -> str:
    robots = summary["robots"]
    team = _count(robots, "robot")
    planned = summary.get("scenario_robots", robots)
    if planned != robots:
        team += f" ({planned} in the scenario)"
    return (f"{summary['scenario']} · {summary['controller']} · seed {summary['seed']} · "
            f"{_count(summary['steps'], 'step')} · {team} · {_count(summary['humans'], 'human')}")


def _outcome(summary: dict) -> list[str]:
    if not summary["robots"]:
        return ["no robot took part: success, safety and coverage say nothing about this run"]
    fin = summary["final"]
    lines = [f"success {summary['success']}  safe {summary['safe']}  "
             f"failures {len(summary['failures'])}  ({SAFETY})",
             f"final H   {_fmt(fin['H']):>7}  ({MEANING['H']})"]
    if fin.get("Hr") is not None:
        lines.append(f"      H^r {_fmt(fin['Hr']):>7}  ({MEANING['Hr']})")
    lines.append(f"      E   {_fmt(fin['E']):>7}  ({MEANING['E']})")
    return lines


def _ending(summary: dict) -> list[str]:
    lines = []
    if summary.get("interrupted"):
        lines.append(f"stopped at step {summary['steps']} (Ctrl-C or `launch.py stop`)")
    left = summary.get("robots_left") or []
    if left:
        lines.append("robots that left: " + ", ".join(
            f"{e['robot']} at step {e['step']}" + (f" ({e['how']})" if e.get("how") else "")
            for e in left))
    return lines


def _errors(summary: dict) -> list[str]:
    """The robots whose controller raised (failures of kind controller_error)."""
    n = summary["solver"].get("controller_errors", 0)
    if not n:
        return []
    first = [f for f in summary["failures"] if f["kind"] == "controller_error"]
    said = "; ".join(f"robot {f['robot']} at step {f['step']}: {f['error']}" for f in first[:3])
    return [f"controller errors {n} (robot-steps whose controller raised; each got the stop "
            f"input): {said}"]


def wall_line(summary: dict) -> str:
    """The wall time as what it is: in real time the run's own clock (so per robot-step it
    says nothing); else the time from step 0 to the end, the process start-up said apart."""
    wall = summary["wall_s"]
    startup = summary.get("startup_s")
    start = (f"; {startup:.1f} s more for the processes to start and end" if startup is not None
             else "")
    if summary.get("mode") == "realtime":
        return (f"wall {wall:.1f} s from step 0 to the end, on the wall clock (real time: one "
                f"step per dt){start}")
    per = summary.get("wall_ms_per_robot_step")
    rate = f", {per:.2f} ms per robot-step" if per is not None else ""
    what = "in this process, set-up included" if summary.get("mode") == "inprocess" \
        else "from step 0 to the end"
    return f"wall {wall:.1f} s {what}{rate}{start}"


def print_summary(summary: dict, out, file=sys.stdout) -> None:
    """Print `summary` (a summary.json dict) for a person; `out` is the run folder or None."""
    sv = summary["solver"]
    md = summary["min_distances"]
    lines = [_header(summary), *_outcome(summary)]
    lines += [
        f"min distance [m]: robot-human {_fmt(md['robot_human'])}  robot-obstacle "
        f"{_fmt(md['robot_obstacle'])}  robot-robot {_fmt(md['robot_robot'])}  "
        "(lowest over the run, from robot centres)",
        f"controller step [ms]: p50 {sv['step_ms_p50']:.2f}  p99 {sv['step_ms_p99']:.2f}  "
        f"max {sv['step_ms_max']:.2f}  fallbacks {sv['fallbacks']}  "
        f"escapes {sv.get('escapes', 0)}",
    ]
    sources = sv.get("command_sources") or {}
    if sum(sources.values()):
        total = sum(sources.values())
        shares = "  ".join(f"{k} {n} ({100 * n / total:.1f} %)" for k, n in sources.items())
        lines.append(f"commands from: {shares}  (solve: an OSQP solution of the robot's MPC)")
    lines += _errors(summary)
    lines += _ending(summary)
    if "wall_s" in summary:
        lines.append(wall_line(summary))
    if out is not None:
        lines.append(f"outputs in {out}")
    print("\n".join(lines), file=file)
