"""Test session setup: one persistent compilation cache for the whole session.

Many tests compile the same small programs (the smoke preset's training chunk, evaluation,
the environment's step); XLA's persistent cache lets the second compile of an identical
program load the first one's executable instead of compiling again.
"""

import tempfile

import jax

jax.config.update("jax_compilation_cache_dir", tempfile.mkdtemp(prefix="modqn-test-xla-"))
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
