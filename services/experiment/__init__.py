"""Evaluation harness code: what judges a run against the simulator's ground truth.

Besides the simulator (which publishes it) and the recorder (which keeps it), only this package may
read ``mp/<cell>/truth/**`` (``tests/test_truth_isolation.py``).  What it reads is for a display or a
verdict, never an input of a plan or a primitive.
"""
