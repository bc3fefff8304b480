"""Training windows from labelled logs: preparation, caching, splits, batching."""
