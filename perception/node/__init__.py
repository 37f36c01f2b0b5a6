"""What the GAP8 runs: the perception node process, the CNN runtime, the models and their
files, the model names, the frame channel, the int8 runtime and the shipped weights.

Imports only `link` and itself (tests/test_layering.py): the node never sees the world or
the offline tools.
"""

# Before anything imports torch: one instruction-set level for its kernels (isa.py).
from perception.node import isa as _isa  # noqa: F401,E402
