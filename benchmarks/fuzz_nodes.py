"""Longer fuzzing of what the processes receive: the properties of tests/test_fuzz.py, many more
examples, and the reasons every rejection was given.

Every decoder, the world's and a robot's handlers (called directly, as the Zenoh callbacks call
them; the world on a real loopback session), and the scenario loader.  An exception that
escapes, or a property that fails, ends the run with its falsifying example and exit code 1.

    python benchmarks/fuzz_nodes.py                  # 10 000 examples per property (~6 min)
    python benchmarks/fuzz_nodes.py --examples 300   # a quick look
"""

from __future__ import annotations

import argparse
import logging
import sys
import tempfile
import time
import warnings
from collections import Counter
from pathlib import Path

ROOT = Path(__file__).resolve().parent.parent
sys.path.insert(0, str(ROOT))

from hmpcc.startup import apply_startup_env  # noqa: E402

apply_startup_env()

from hypothesis import HealthCheck, given, settings  # noqa: E402
from hypothesis import strategies as st  # noqa: E402

from hmpcc.contract.scenario import load_scenario, resolve, with_overrides  # noqa: E402
from hmpcc.transport.zenoh_io import open_session, session_config  # noqa: E402
from tests import test_fuzz as tf  # noqa: E402
from tests.distributed_util import endpoint, free_port  # noqa: E402
from tests.fuzz_cases import (  # noqa: E402
    STEPS,
    WorldHarness,
    payloads,
    robot_node,
    scenario_files,
    scenario_tables,
)


def _run(name: str, examples: int, prop, *strategies) -> float:
    t0 = time.perf_counter()
    given(*strategies)(settings(max_examples=examples, deadline=None, database=None,
                                suppress_health_check=list(HealthCheck))(prop))()
    wall = time.perf_counter() - t0
    print(f"  {name}: {examples} examples, {wall:.1f} s", flush=True)
    return wall


def _report(title: str, reasons: dict) -> None:
    total = sum(reasons.values())
    print(f"{title}: {total} rejections, {len(reasons)} reasons")
    for reason, n in sorted(reasons.items(), key=lambda kv: -kv[1])[:25]:
        print(f"  {n:8d}  {reason}")


def _robot_properties(robot):
    """The two robot properties bound to one robot node (hypothesis wants no defaults)."""
    return (lambda d: tf.robot_views_property(robot, d),
            lambda p, k, t: tf.robot_handlers_property(robot, p, k, t))


def main(examples: int) -> int:
    logging.basicConfig(level=logging.CRITICAL)  # the drops are counted, not logged here
    warnings.simplefilter("ignore", RuntimeWarning)  # overflow inside far-out (legal) values
    print(f"fuzzing with {examples} examples per property")
    decoded: Counter = Counter()
    _run("decoders", examples, lambda p, k: tf.decoders_property(p, k, decoded),
         payloads(tf.VALID), tf.ANY_KEY)
    _report("decoders", decoded)

    s = resolve(with_overrides(load_scenario("crowd"), robots=3, humans=2, duration=1e4))
    with tempfile.TemporaryDirectory() as tmp, \
            open_session(session_config("peer", [], [endpoint(free_port())])) as session:
        world = WorldHarness(session, s, Path(tmp) / "world")
        _run("world commands", examples // 4, lambda d: tf.world_commands_property(world, d),
             st.data())
        _run("world handlers", examples, lambda p, k, a: tf.world_handlers_property(
            world, p, k, a), payloads(tf.VALID), tf.ANY_KEY, st.booleans())
        _report("world", world.node.drops.counts)
        world.node.rec.finish(world.node.runtime_summary(0.0, 1))

    robots: Counter = Counter()
    for name in ("crowd", "maze", "convex", "turtlebot"):
        robot = robot_node(resolve(load_scenario(name)))
        views, handlers = _robot_properties(robot)
        _run(f"robot views ({name})", examples // 4, views, st.data())
        _run(f"robot handlers ({name})", examples // 2, handlers, payloads(tf.VALID),
             tf.ANY_KEY, STEPS)
        robots.update(robot.drops.counts)
    _report("robots", robots)

    keys: Counter = Counter()
    with tempfile.TemporaryDirectory() as tmp:
        _run("scenario files", examples // 2,
             lambda d: tf.scenario_file_property(Path(tmp), d, keys), scenario_files(tf.BASE))
    _run("scenario tables", examples, lambda t: tf.scenario_table_property(t, keys),
         scenario_tables(tf.BASE))
    _report("scenarios (by key)", keys)
    print("no exception escaped; every rejection had a reason")
    return 0


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--examples", type=int, default=10_000, help="per property")
    sys.exit(main(parser.parse_args().examples))
