"""Foundations every layer may use: errors, settings, atomic I/O, progress bars, the typed config check."""
