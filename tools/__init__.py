"""Data tooling: SUMO simulator, dataset converters, benchmarks."""
