"""One instruction-set level for the node's kernels, whatever the CPU and the environment.

Imported first by :mod:`perception.node` (its ``__init__``), so it runs before torch is
imported in any process that loads a model: the node, ``sitl run``'s node process,
``perception bench``, the offline tools that build on the node's models.

Why: flights are bit-identical across x86-64 machines with AVX2 only if every kernel a
flight's numbers go through computes the same bits on each. Measured (docs/results.md
§Identical across machines, ``scripts/isa_identity.sh``): numpy, scipy, numba, JSBSim and
the renderer already do (``NPY_DISABLE_CPU_FEATURES``, ``NUMBA_CPU_NAME=generic`` leave the
kneel flight as it was); torch's kernels do not, because they pick their code by CPU at run
time:

- oneDNN (the int8 backbone's convolutions on the ``onednn`` engine, and the float
  models' convolutions): its AVX2, AVX-512 and AVX-512 VNNI kernels accumulate in
  different orders, so each gives other outputs (``ONEDNN_MAX_CPU_ISA=AVX512_CORE``
  and ``=AVX2`` each change the int8 model's outputs on an AVX-512 VNNI host; ``=AVX2``
  changes the float models' too). Capped at AVX2 here (:data:`PINNED`), the oldest level
  the project supports, so an AVX2 laptop and an AVX-512 server run the same kernels.
- MKL (the float linear layers: the state branch and the regressor, in float and int8
  models): ``MKL_CBWR=AVX2`` selects MKL's conditional-numerical-reproducibility AVX2
  branch, documented to give the same results on every Intel CPU with AVX2 at a fixed
  thread count (the node runs one thread). On non-Intel CPUs MKL uses its own AUTO
  branch instead, so Intel-vs-AMD identity of those layers rests on MKL, not on this pin,
  and has not been measured (no Intel machine at hand).
- ATen's own vectorised kernels (``ATEN_CPU_CAPABILITY``): capped at ``avx2`` too; this
  changed no output on the AVX-512 host measured, and costs nothing measurable.

The values are set, not defaulted: a user's ``ONEDNN_MAX_CPU_ISA=AVX512_CORE_AMX`` must not
change a flight. Each library reads its variable once, at its first use, which is why
this must run before torch does any work (importing torch first is harmless, running a
convolution first is not).

Cost (docs/speed.md §The AVX2 pin): on the AVX-512 VNNI host measured, int8 inference
went from ~0.16-0.31 to ~0.44-0.45 ms a frame (AVX2 has no VNNI int8 dot product) and
float from ~0.61-0.65 to ~0.76-0.81 ms, still 45x under the GAP8's modelled 20.8 ms, which
is what a flight sees: only a run's wall time moves. Training and dataset generation
import the node's models, so they run capped too (and reproduce across machines as well).
"""

from __future__ import annotations

import os

#: Environment variable → value, set in this process (and inherited by its children).
PINNED = {
    "ONEDNN_MAX_CPU_ISA": "AVX2",
    "MKL_CBWR": "AVX2",
    "ATEN_CPU_CAPABILITY": "avx2",
}


def pin() -> None:
    """Set :data:`PINNED` in ``os.environ`` (overriding what the user set)."""
    os.environ.update(PINNED)


pin()
