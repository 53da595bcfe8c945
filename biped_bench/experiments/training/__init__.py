"""Training and its bookkeeping: train, evaluate, sweeps and the benchmark, run status."""
