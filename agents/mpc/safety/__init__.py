"""The MPC's safety stage (docs/design.md, "The safety stage"): one module per part.

`paths` (people's predicted paths, from the predictor's means alone), `backup` (a plan's
braking backup and the escape manoeuvres that seed extra solves), `yielding` (which plans
close in on a person about to be near), `score` (`Score`, the one typed score and its
ordering key) and `stage` (`SafetyStage`: which plan flies).
"""

from agents.mpc.safety.score import Score
from agents.mpc.safety.stage import FALLBACK, MANOEUVRE, SOLVE, SafetyStage, StageHooks

__all__ = ["FALLBACK", "MANOEUVRE", "SOLVE", "SafetyStage", "Score", "StageHooks"]
