"""Fused compute kernels of the graph models: grouped LSTM cells and the C++ roll-outs."""
