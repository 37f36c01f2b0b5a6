"""What the GAP8 runs: the perception node process, the CNN runtime, the models and their
files, the model names, the frame channel, the int8 runtime and the shipped weights.

Imports only `link` and itself (tests/test_layering.py): the node never sees the world or
the offline tools.
"""
