"""Test session setup: one persistent compilation cache for the whole session.

Many tests compile the same small programs (the smoke preset's training chunk, evaluation,
the environment's step); XLA's persistent cache lets the second compile of an identical
program load the first one's executable instead of compiling again.

XLA_FLAGS is part of the cache's key. It sets the one flag that `modqn.parallel` changes for a
worker on one core to that flag's default: a worker keeps a flag its caller set, so the workers
of tests/test_parallel.py compile this process's programs and load them from the cache. That
file checks the one-core flags, and that they give the same numbers, on its own.
"""

import os
import tempfile

SCHEDULER = "--xla_cpu_enable_concurrency_optimized_scheduler"
if SCHEDULER not in os.environ.get("XLA_FLAGS", ""):  # read when JAX's backend starts
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {SCHEDULER}=true".strip()

import jax  # noqa: E402

jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="modqn-test-xla-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
