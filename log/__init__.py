"""The flight log: its one schema (`log.messages`, the typed messages, and `log.schemas`,
the topic table and JSON Schemas), the Foxglove builders, the MCAP writer the world writes
with and the reader the tools read with (salvaging damaged files).

It imports no other StateFly package, so the world (`sitl`) and the analysis tools
(`tools`) share it without depending on each other.
"""
