"""The StateFly MAVLink v2 dialect: ``statefly.xml`` and ``statefly.py``, the module
pymavlink's generator made from it (wire protocol 2.0, see :mod:`link.dialect.generate`).

Encode with ``link.dialect.statefly``; decode streams with :mod:`link.parser`.
"""
