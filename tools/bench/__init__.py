"""CPU latency and throughput benchmarks (scripts printing JSON)."""
