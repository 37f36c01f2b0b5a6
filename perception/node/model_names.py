"""The project's one vocabulary of model names (no torch: every layer may import it).

Two kinds of name, never mixed:

* **Flight models** (:data:`FLIGHT_MODELS`), the names a user flies and reads:
  ``stateful`` (the paper's new model: the shipped CNN with the MLP state fusion),
  ``stateless`` (the paper's baseline: the shipped image-only PULP-Frontnet) and
  ``oracle`` (the truth-fed stand-in for the GAP8, no CNN). ``sitl run --model``, the
  flight log's ``model`` metadata and the ``flightlog`` tools use these; anything else is
  a model file, named by its stem.
* **Architectures** (``perception.node.models.MODEL_NAMES``: stateless, single, fc, double,
  mlp), the paper's Table 1 variants: what training, model files and the wire's
  ``STATEFLY_MODEL_*`` enum (the architecture that produced a pose) name.

:data:`ARCHITECTURE` maps the two shipped flight models to their architectures (and so to
the shipped weights' folders); :func:`flight_model` goes back.
"""

from __future__ import annotations

STATEFUL = "stateful"
STATELESS = "stateless"
ORACLE = "oracle"
#: What can play the GAP8 in a flight, by name.
FLIGHT_MODELS = (STATEFUL, STATELESS, ORACLE)
#: The shipped CNNs: flight model → architecture (``perception.node.models.MODEL_NAMES``).
ARCHITECTURE = {STATEFUL: "mlp", STATELESS: "stateless"}
#: The paper's comparison: the new model against the baseline.
BASELINE = STATELESS
NEW = STATEFUL


def flight_model(architecture: str) -> str:
    """The flight model of a shipped architecture (``mlp`` → ``stateful``); any other
    architecture keeps its own name (no flight model is called after it)."""
    for flight, arch in ARCHITECTURE.items():
        if arch == architecture:
            return flight
    return architecture
