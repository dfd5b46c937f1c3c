"""Metrics, evaluation of trained models and the Table 1 benchmark."""
