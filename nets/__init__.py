"""nets: JAX (and PyTorch) networks that learn the moth's inverse map, pruning and Monte Carlo."""
