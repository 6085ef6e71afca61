"""Test session setup: test processes, and one persistent compilation cache for all of them.

The suite is mostly XLA compiling programs, and one test process kept 2 cores only 68% busy
(docs/performance.md): it runs in one test process per core (pytest-xdist, at most
`MAX_WORKERS`), each file in one process, so that a file's module fixtures are built once
(`--dist loadgroup`, pyproject.toml, with one group per file or per `SHARED_PROCESS` group).

Many tests compile the same programs (the smoke preset's training chunk, evaluation, the
environment's step), in one process or in several; XLA's persistent cache, one folder for the
session's processes (`CACHE`), lets the second compile of an identical program load the first
one's executable instead of compiling again.

XLA_FLAGS is part of the cache's key. It sets the one flag that `modqn.host.parallel` changes for a
worker on one core to that flag's default: a worker keeps a flag its caller set, so the workers
of tests/host/test_parallel.py compile this process's programs and load them from the cache. That
file checks the one-core flags, and that they give the same numbers, on its own.

The suite compiles with quicker code generation (`FAST_COMPILE`): LLVM's optimisation level 0
and XLA's CPU fusion emitters off. XLA's own passes (fusion, simplification) all run; the code
is slower, and the suite's programs run for seconds but compile for minutes (docs/startup.md,
"The test suite"). The tests marked `production_flags` (the jit-against-no-jit checks, which
would catch a miscompilation) compile their programs with `production_jit`, with the code
generation of the XLA_FLAGS the suite was started with, as a user's process compiles.
"""

import functools
import gc
import os
import shutil
import subprocess
import sys
import tempfile

import pytest

USER_FLAGS = "MODQN_TEST_USER_XLA_FLAGS"
"""XLA_FLAGS as the suite was started with, before this file added its own."""
SCHEDULER = "--xla_cpu_enable_concurrency_optimized_scheduler"
FAST_COMPILE = ("--xla_backend_optimization_level=0", "--xla_cpu_use_fusion_emitters=false")

os.environ.setdefault(USER_FLAGS, os.environ.get("XLA_FLAGS", ""))
_flags = os.environ.get("XLA_FLAGS", "")  # read when JAX's backend starts
if SCHEDULER not in _flags:
    _flags = f"{_flags} {SCHEDULER}=true"
for _flag in FAST_COMPILE:
    if _flag.split("=")[0] not in _flags:
        _flags = f"{_flags} {_flag}"
os.environ["XLA_FLAGS"] = _flags.strip()

import jax  # noqa: E402

MAX_WORKERS = 4
"""Test processes for `-n auto`: one per core, at most this many (each holds its own JAX)."""


def pytest_xdist_auto_num_workers(config) -> int:
    cores = len(os.sched_getaffinity(0)) if hasattr(os, "sched_getaffinity") else os.cpu_count()
    return max(1, min(MAX_WORKERS, cores or 1))


COSTLIEST_FIRST = (
    "tests/host/test_runner.py",
    "tests/agent/test_networks.py",
    "tests/envs/cleaner/test_cleaner.py",
    "tests/agent/test_loop.py",
    "tests/agent/test_learner.py",
    "tests/host/test_gym_loop.py",
    "tests/host/test_sharding.py",
    "tests/host/test_parallel.py",
    "tests/apps/bench/test_env_bench.py",
    "tests/test_cli.py",
    "tests/apps/test_reproduce.py",
    "tests/envs/cleaner/test_gym_env.py",
    "tests/envs/cleaner/test_gym_vector.py",
    "tests/evaluation/test_evaluation.py",
)
"""Files by their time in `pytest --durations=0`, costliest first: the test processes start
on them (pyproject.toml: `--no-loadscope-reorder`, else pytest-xdist hands out the groups with
the most tests first), so that the session does not end with one process on a long file while
the other waits. A file of `SHARED_PROCESS` goes with its group, whose place is its first
file's: test_runner.py's group is the costliest. The first two compile different programs;
the files after them that train the smoke preset load its program from the cache. Other files
follow, in collection order."""


SHARED_PROCESS = {
    "tests/host/test_runner.py": "tests/host/run-folders",
    "tests/host/test_reliability.py": "tests/host/run-folders",
    "tests/host/test_sharding.py": "tests/host/run-folders",
    "tests/host/test_parallel.py": "tests/host/run-folders",
    "tests/apps/test_reproduce.py": "reproductions",
    "tests/test_scripts.py": "reproductions",
}
"""Files that run in one test process, under one group name, one after the other, so that the
session fixtures they read are built once: the run folders of tests/host/conftest.py (the
two-device and pinned-worker tests compare their runs with the smoke run), and the smoke
reproduction (`reproduced`) that test_scripts.py's script resumes."""


def pytest_collection_modifyitems(config, items):
    rank = {name: index for index, name in enumerate(COSTLIEST_FIRST)}

    def file_of(item) -> str:
        return item.path.relative_to(config.rootpath).as_posix()

    items.sort(key=lambda item: rank.get(file_of(item), len(rank)))  # stable: files keep order
    # `--dist loadgroup` (pyproject.toml) hands out one group at a time: a file, or the files
    # of SHARED_PROCESS together.
    for item in items:
        if item.get_closest_marker("xdist_group") is None:
            name = file_of(item)
            item.add_marker(pytest.mark.xdist_group(SHARED_PROCESS.get(name, name)))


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
    # pytest then collects garbage five times, to report exceptions raised in finalizers, each
    # collection a scan of the whole heap. Frozen, the heap is left out of them; what a
    # finalizer raises during a test is still reported with that test.
    gc.freeze()


FULL_COLLECTION_EVERY = 1000
"""In a test process, Python's collector runs a full collection after this many collections of
its middle generation (10 by default). A test process ends up holding JAX's caches of hundreds
of traced and compiled programs, and each full collection scans all of it; at the default, full
collections took a tenth of the suite's CPU (docs/startup.md, "The test suite"). Rarer full
collections free the same garbage, later."""
gc.set_threshold(*gc.get_threshold()[:2], FULL_COLLECTION_EVERY)

jax.config.update("jax_compilation_cache_dir", _cache_dir())
# The processes tests start (`python -c "import modqn ..."`) use it too, not the user's cache.
os.environ["MODQN_CACHE_DIR"] = _cache_dir()
jax.config.update("jax_persistent_cache_min_compile_time_secs", 0.0)
jax.config.update("jax_persistent_cache_min_entry_size_bytes", 0)

from modqn import compile_cache  # noqa: E402  (a cache folder is set: it keeps the suite's)

# The instruction set `import modqn` compiles for where it sets the cache (AVX-512 processors),
# so that the suite's processes and the ones it starts compile the same programs.
os.environ["XLA_FLAGS"] = compile_cache.isa_flags(
    os.environ["XLA_FLAGS"], compile_cache.cpu_flags()
)


def pytest_configure(config):
    config.addinivalue_line(
        "markers",
        "production_flags: jit against no jit, the jitted program compiled with the starting "
        "XLA flags' code generation (the `production_jit` fixture), as a user's process compiles",
    )


XLA_DEFAULT_OPTIMIZATION_LEVEL = 3
"""`xla_backend_optimization_level` in XLA's default debug options, for a JAX whose Python
bindings do not show them."""


def _user_optimization_level() -> int:
    """LLVM's optimisation level in a process started with the suite's starting XLA_FLAGS, which
    do not set it: XLA's default, as its debug options say once those flags are parsed, read in
    a child process (flags are parsed once per process, and this one's include `FAST_COMPILE`)."""
    read = (
        "from jax._src.lib import xla_client as xc; "
        "print(xc.CompileOptions().executable_build_options.debug_options"
        ".xla_backend_optimization_level)"
    )
    env = dict(os.environ, XLA_FLAGS=os.environ[USER_FLAGS])
    done = subprocess.run([sys.executable, "-c", read], env=env, capture_output=True, text=True)
    if done.returncode != 0:  # the private bindings moved
        return XLA_DEFAULT_OPTIMIZATION_LEVEL
    return int(done.stdout.strip())


@pytest.fixture(scope="session")
def production_jit():
    """`jax.jit` compiling as a user's process does: each `FAST_COMPILE` setting the suite added
    is set back, per program (compiler options), to the starting flags' value."""
    started = os.environ[USER_FLAGS]
    options = {}
    if "--xla_backend_optimization_level" not in started:
        options["xla_backend_optimization_level"] = _user_optimization_level()
    if "--xla_cpu_use_fusion_emitters" not in started:
        options["xla_cpu_use_fusion_emitters"] = True  # XLA's default
    return functools.partial(jax.jit, compiler_options=options)


@pytest.fixture(scope="session")
def reproduced(tmp_path_factory):
    """The smoke preset's reproduction, 2 seeds, 2 evaluation episodes: read by
    tests/apps/test_reproduce.py, and resumed finished by tests/test_scripts.py (one test
    process, `SHARED_PROCESS`)."""
    from modqn.apps.reproduce import reproduce

    out = tmp_path_factory.mktemp("repro")
    reproduce("smoke", seeds=2, out=out, episodes=2, progress=False)
    return out
