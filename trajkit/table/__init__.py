"""The canonical track table (15 Hz unless a spec says otherwise) and what reads it: schema, shared stages,
resampling, windows, batches."""
