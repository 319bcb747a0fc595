"""Recorded trajectories: the step table as native format, converters, streaming, allowed-root paths."""
