"""Builders of test inputs (clips, rigs, files), shared by test modules so that no test module imports another."""
