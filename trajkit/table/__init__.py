"""The canonical 15 Hz track table and what reads it: schema, shared stages, resampling, windows, batches."""
