"""Recorder and replay: bus traffic to MCAP files that standard tools open, and back onto the bus."""
