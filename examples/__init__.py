"""Examples of a user's own code for the harness, importable from the repository root.

``python launch.py run convex --controller examples.lloyd:LloydController`` runs the Lloyd
controller of `examples.lloyd`; ``--set controller.predictor=examples.still:StillPredictor``
swaps HMPCC's human predictor for the one of `examples.still` (docs/api.md).
"""
