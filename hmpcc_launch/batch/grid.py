"""A sweep's runs: ``--seeds`` and ``--grid`` read (`parse_seeds`, `parse_axis`), every
combination planned and its scenario built and checked before anything runs (`plan_sweep`).

A grid axis is a dotted scenario key and its values, written as ``--set`` writes one value
(``controller.alpha=0.1,0.01``; a value is read as TOML, else taken as a string, and a comma
inside brackets, braces or quotes belongs to the value: ``robots.u_max=[1, 1],[2, 2]``).
"""

from __future__ import annotations

import hashlib
import itertools
import re
from collections.abc import Sequence
from dataclasses import dataclass
from pathlib import Path

from hmpcc.contract.scenario import (
    Scenario,
    ScenarioError,
    load_scenario,
    parse_setting,
    setting_text,
    with_overrides,
)
from hmpcc_launch.experiments.catalog import controller_variant

# what a sweep sets for each run itself, so a grid or --set of it would be lost (and the flag)
_SWEEP_KEYS = {"seed": "--seeds", "controller.kind": "--controllers"}
_SAFE = re.compile(r"[^A-Za-z0-9._=+-]")  # characters kept in a folder name
MAX_FOLDER = 80  # characters of a cell's folder name before it is shortened with a hash
REPLICATE_STRIDE = 10**6  # the sensing seeds of a seed's replicates: seed + k * stride


def replicate_settings(seed: int, replicate: int) -> tuple:
    """The ``--set`` settings of replicate `replicate` of episode `seed`: the same episode
    sensed through another draw of its sensor (`sensing.seed`); none for replicate 0, which is
    the episode as it runs without."""
    return () if replicate == 0 else (("sensing.seed", seed + replicate * REPLICATE_STRIDE),)


@dataclass(frozen=True, slots=True)
class Axis:
    """One ``--grid KEY=V1,V2,…``: a dotted scenario key and its values (TOML values)."""

    key: str
    values: tuple


@dataclass(frozen=True, slots=True)
class SweepRun:
    """One run of a sweep: its grid cell ((key, value) per axis), controller label and seed."""

    cell: tuple[tuple[str, object], ...]
    controller: str  # a label of experiments.catalog.CONTROLLERS or package.module:Name
    seed: int

    @property
    def path(self) -> Path:
        """The run's folder relative to the sweep's: CELL/CONTROLLER/seedNN."""
        parts = [cell_folder(self.cell)] if self.cell else []
        return Path(*parts, self.controller.replace(":", "-"), f"seed{self.seed:02d}")


def cell_folder(cell: Sequence[tuple[str, object]]) -> str:
    """A folder name that says the cell (``humans.count=9_controller.alpha=0.01``); one that
    had to be changed to be a safe name, or was too long, ends in a hash of the exact cell, so
    that two cells never share a folder."""
    exact = "_".join(setting_text(k, v) for k, v in cell)
    safe = _SAFE.sub("-", exact.replace(" ", ""))
    if safe == exact and len(safe) <= MAX_FOLDER:
        return safe
    digest = hashlib.sha1(exact.encode()).hexdigest()[:8]
    return f"{safe[:MAX_FOLDER]}-{digest}"


def parse_seeds(text: str) -> tuple[int, ...]:
    """``N`` (seeds 0..N-1) or ``A-B`` (A..B, both included); ValueError otherwise."""
    head, dash, tail = text.strip().partition("-")
    try:
        if dash:
            first, last = int(head), int(tail)
        else:
            first, last = 0, int(head) - 1
    except ValueError:
        raise ValueError(f"--seeds: expected N or A-B (e.g. 10 or 5-9), got {text!r}") from None
    if first < 0 or last < first:
        raise ValueError(f"--seeds {text!r}: no seeds (give N >= 1, or A-B with 0 <= A <= B)")
    return tuple(range(first, last + 1))


def split_values(text: str) -> list[str]:
    """Split at the commas outside brackets, braces and quotes."""
    out, depth, quote, start = [], 0, "", 0
    for i, ch in enumerate(text):
        if quote:
            quote = "" if ch == quote else quote
        elif ch in "\"'":
            quote = ch
        elif ch in "[{":
            depth += 1
        elif ch in "]}":
            depth -= 1
        elif ch == "," and depth == 0:
            out.append(text[start:i])
            start = i + 1
    out.append(text[start:])
    return [v.strip() for v in out]


def parse_axis(text: str) -> Axis:
    """``KEY=V1,V2,…`` as an Axis; ScenarioError naming the key for an empty list."""
    key, eq, raw = text.partition("=")
    key = key.strip()
    if not eq or not key:
        raise ScenarioError(f"--grid {text!r}: expected KEY=V1,V2,... with a dotted scenario "
                            "key, e.g. controller.alpha=0.1,0.01")
    values = split_values(raw)
    if not raw.strip() or any(not v for v in values):
        raise ScenarioError(f"--grid {key}: an empty value in {raw!r}; give one or more values "
                            "separated by commas")
    parsed = tuple(parse_setting(f"{key}={v}")[1] for v in values)
    return Axis(parse_setting(f"{key}={values[0]}")[0], parsed)


def check_axes(axes: Sequence[Axis], settings: Sequence[tuple[str, object]]) -> None:
    """Refuse an axis the sweep sets itself, a key given twice, or a value with no effect."""
    seen: set[str] = set()
    for axis in axes:
        if axis.key in _SWEEP_KEYS:
            raise ScenarioError(f"--grid {axis.key}: the sweep sets it for each run "
                                f"(use {_SWEEP_KEYS[axis.key]})")
        if axis.key in seen:
            raise ScenarioError(f"--grid {axis.key}: given twice; put all its values in one "
                                "--grid")
        if len(set(map(repr, axis.values))) != len(axis.values):
            raise ScenarioError(f"--grid {axis.key}: a value is repeated in {list(axis.values)}")
        seen.add(axis.key)
    for key, _ in settings:
        if key in _SWEEP_KEYS:
            raise ScenarioError(f"--set {key}: the sweep sets it for each run "
                                f"(use {_SWEEP_KEYS[key]})")


def make_scenario(base: Scenario, run: SweepRun, settings: Sequence[tuple[str, object]] = ()
                  ) -> Scenario:
    """The resolved scenario of a run: `base` (as loaded) with, in order, the controller
    variant's settings, the sweep's ``--set``, the run's grid values, then its seed and
    controller.  The density and starts come from the seed, so every controller and every
    cell that leaves them alone sees the same map and starts: a paired comparison."""
    kind, variant = controller_variant(run.controller)
    pairs = [parse_setting(t) for t in variant] + list(settings) + list(run.cell)
    return with_overrides(base, seed=run.seed, controller=kind, settings=pairs)


def plan_sweep(source: str, axes: Sequence[Axis], controllers: Sequence[str],
               seeds: Sequence[int], settings: Sequence[tuple[str, object]] = ()
               ) -> list[tuple[SweepRun, Scenario]]:
    """Every run (grid cells in the order of the axes, the first slowest, then controllers,
    then seeds) with its resolved scenario.  Raises ScenarioError (or ValueError, PluginError)
    naming the key or the flag, before anything runs."""
    if not controllers:
        raise ValueError("--controllers: give at least one controller")
    for label in controllers:
        controller_variant(label)
    check_axes(axes, settings)
    base = load_scenario(source)
    for axis in axes:  # each value alone first, so that the error names it
        for value in axis.values:
            try:
                with_overrides(base, settings=[*settings, (axis.key, value)])
            except ScenarioError as e:
                raise ScenarioError(f"--grid {setting_text(axis.key, value)}: {e}") from None
    cells = itertools.product(*[[(a.key, v) for v in a.values] for a in axes])
    runs = [SweepRun(tuple(cell), c, s) for cell in cells for c in controllers for s in seeds]
    planned = []
    for run in runs:
        try:
            planned.append((run, make_scenario(base, run, settings)))
        except ScenarioError as e:
            where = ", ".join(setting_text(k, v) for k, v in run.cell) or "no grid"
            raise ScenarioError(f"--grid cell ({where}), {run.controller}, seed {run.seed}: "
                                f"{e}") from None
    return planned
