"""One vocabulary of model names (``perception.node.model_names``): the flight models, the
architectures, and every place that names them agree."""

from link.dialect import statefly as mavlink
from perception.node import model_names as names
from perception.node.models import MODEL_NAMES
from perception.node.runtime import ALIASES
from perception.node.weights import SHIPPED, shipped_dir
from sitl import gap8, stm32


def test_the_flight_models_are_the_user_facing_three() -> None:
    assert names.FLIGHT_MODELS == ("stateful", "stateless", "oracle")
    assert (names.BASELINE, names.NEW) == ("stateless", "stateful")
    # The world's list of what can play the GAP8 is the same one (until it imports it).
    assert gap8.NAMED_MODELS == names.FLIGHT_MODELS


def test_shipped_flight_models_map_to_architectures_with_weights() -> None:
    assert names.ARCHITECTURE == {"stateful": "mlp", "stateless": "stateless"}
    assert set(names.ARCHITECTURE.values()) <= set(MODEL_NAMES)
    assert SHIPPED == ("stateless", "mlp") and ALIASES == {"stateful": "mlp"}
    for architecture in SHIPPED:
        assert (shipped_dir(architecture) / "model.pt").is_file()


def test_the_wire_enum_names_the_architectures() -> None:
    enum = {k.removeprefix("STATEFLY_MODEL_").lower() for k, v in vars(mavlink).items()
            if k.startswith("STATEFLY_MODEL_") and isinstance(v, int)} - {"enum_end"}
    assert enum == set(MODEL_NAMES) | {names.ORACLE}
    # What the STM32 logs as a prediction's model: the architecture's name, or the oracle's
    # (its table also holds mavgen's ENUM_END sentinel, which no pose carries).
    assert set(stm32._MODELS.values()) - {"enum_end"} == set(MODEL_NAMES) | {names.ORACLE}


def test_flight_model_of_an_architecture() -> None:
    assert names.flight_model("mlp") == "stateful"
    assert names.flight_model("stateless") == "stateless"
    assert names.flight_model("fc") == "fc"
