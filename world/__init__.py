"""The world side: ground truth, sensing, the humans, the metrics and the run outputs."""
