"""The GAP8 side: `perception.node` is what the GAP8 runs (imports only `link`); the rest
are the offline tools: the dataset, training, evaluation, comparison, int8 calibration and
the MAC table, which draw on the scene stack (`scene`)."""
