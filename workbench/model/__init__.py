"""The learned controller: the Attention-LSTM, the paper's baselines, training, Table V, closed loop.

Every model maps a window of the 12 paper features, ``(batch, T, 12)`` and normalised with the
training runs' statistics, to the two drive-wheel speeds, also normalised. ``registry`` names them;
``train`` fits one and writes a checkpoint of plain tensors, an ONNX export and ``metrics.json``;
``table_v`` compares them as the paper's Table V; ``policy`` turns a checkpoint back into a
``Controller`` that drives the simulator; ``closed_loop`` counts what it hits.
"""
