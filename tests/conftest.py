"""Test session setup: test processes, and one persistent compilation cache for all of them.

The suite is mostly XLA compiling programs, and one test process kept 2 cores only 68% busy
(docs/performance.md): it runs in one test process per core (pytest-xdist, at most
`MAX_WORKERS`), each file in one process, so that a file's module fixtures are built once
(`--dist loadfile`, pyproject.toml).

Many tests compile the same programs (the smoke preset's training chunk, evaluation, the
environment's step), in one process or in several; XLA's persistent cache, one folder for the
session's processes (`CACHE`), lets the second compile of an identical program load the first
one's executable instead of compiling again.

XLA_FLAGS is part of the cache's key. It sets the one flag that `modqn.parallel` changes for a
worker on one core to that flag's default: a worker keeps a flag its caller set, so the workers
of tests/test_parallel.py compile this process's programs and load them from the cache. That
file checks the one-core flags, and that they give the same numbers, on its own.
"""

import os
import shutil
import tempfile

SCHEDULER = "--xla_cpu_enable_concurrency_optimized_scheduler"
if SCHEDULER not in os.environ.get("XLA_FLAGS", ""):  # read when JAX's backend starts
    os.environ["XLA_FLAGS"] = f"{os.environ.get('XLA_FLAGS', '')} {SCHEDULER}=true".strip()

import jax  # noqa: E402

MAX_WORKERS = 4
"""Test processes for `-n auto`: one per core, at most this many (each holds its own JAX)."""


def pytest_xdist_auto_num_workers(config) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_WORKERS, cores or 1))


CACHE = "MODQN_TEST_XLA_CACHE"
"""The cache folder's environment variable: set by the session's first process (pytest's own,
or its only one), inherited by the test processes pytest-xdist starts. Set it beforehand to
keep a cache across sessions: a folder made here is removed when the session ends."""
_made = []


def _cache_dir() -> str:
    if CACHE not in os.environ:
        os.environ[CACHE] = tempfile.mkdtemp(prefix="modqn-test-xla-")
        _made.append(os.environ[CACHE])
    return os.environ[CACHE]


def pytest_sessionfinish(session):
    for path in _made:
        shutil.rmtree(path, ignore_errors=True)


jax.config.update("jax_compilation_cache_dir", _cache_dir())
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)
