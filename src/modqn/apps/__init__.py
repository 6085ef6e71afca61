"""Applications on top of the library: the paper's reproduction, the live window, benchmarks."""
