"""Modules the diagnosis scripts of benchmarks/ share (not scripts themselves; benchmarks/ is on the path of a
script run from it)."""
