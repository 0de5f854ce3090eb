"""Evaluation harnesses: the services' cores on the lockstep simulator, measured against ground truth."""
