"""Detector: W4 background model, blobs, tracks, the robot blob, autonomous targets."""
