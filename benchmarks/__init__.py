"""dar-mujoco benchmarks: `python -m benchmarks [--quick]` prints tables and writes results/*.json.

Benchmarks are not tests: nothing here asserts; the numbers are for reviewers to rerun.
"""
