"""Machinery shared by every agent: base class, config, normaliser, EMA, checkpoints."""
