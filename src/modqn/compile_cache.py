"""A persistent JAX compilation cache, on from `import modqn` unless MODQN_CACHE_DIR=off."""

from __future__ import annotations

import hashlib
import os
import platform
from collections.abc import Mapping
from pathlib import Path

ENV = "MODQN_CACHE_DIR"
"""Where the cache lives (default `$XDG_CACHE_HOME/modqn/jax/<machine_key>`, or under
`~/.cache`);
`off` leaves JAX's compilation cache as it is (off unless the user set one)."""

MIN_COMPILE_S = 0.1
"""Programs that compiled at least this long are stored (JAX's default, 1 s, keeps out most of
the environment's programs, each a fraction of a second and together seconds)."""

MAX_BYTES = 2 * 1024**3
"""The cache's size bound: the least recently used programs go past it. A bound also makes JAX
take a file lock around each read and write, so that processes sharing the folder never read
an entry another is writing."""

AVX512_MAX_ISA = "--xla_cpu_max_isa=AVX2"
"""The XLA flag modqn's processes compile with on a processor with AVX-512. There XLA adds two
LLVM tuning preferences to the features it compiles for (`+prefer-no-gather`,
`+prefer-no-scatter`), which no processor reports as its own: every program loaded from the
cache then logs an error line per preference ("Target machine feature ... is not supported on
the host machine"). Compiled for AVX2, the programs carry only features the processor has."""

_JAX_OWN = (
    "JAX_COMPILATION_CACHE_DIR",
    "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS",
    "JAX_COMPILATION_CACHE_MAX_SIZE",
)


def cpu_flags() -> set[str]:
    """This processor's instruction-set flags (Linux's /proc/cpuinfo), or none where unknown."""
    try:
        with open("/proc/cpuinfo") as f:
            return {flag for line in f if line.startswith("flags") for flag in line.split()[2:]}
    except OSError:
        return set()


def isa_flags(xla_flags: str, cpu: set[str]) -> str:
    """`xla_flags` with `AVX512_MAX_ISA` added where the processor has AVX-512 and the flags
    choose no instruction set of their own (the user's choice stands)."""
    if "avx512f" not in cpu or "--xla_cpu_max_isa" in xla_flags:
        return xla_flags
    return f"{xla_flags} {AVX512_MAX_ISA}".strip()


def machine_key() -> str:
    """A short digest of this processor (architecture, model, instruction-set flags): programs
    compiled for one processor can fail with an illegal instruction on another, so a home
    folder shared by different machines keeps one cache per processor kind."""
    text = platform.machine()
    try:
        with open("/proc/cpuinfo") as f:
            lines = [line for line in f if line.startswith(("model name", "flags", "Features"))]
        text += "".join(sorted(set(lines)))
    except OSError:
        text += platform.processor()
    return hashlib.sha256(text.encode()).hexdigest()[:12]


def default_dir(environ: Mapping[str, str] = os.environ) -> Path:
    """`$XDG_CACHE_HOME/modqn/jax/<machine_key>`, or `~/.cache/modqn/jax/<machine_key>`."""
    base = environ.get("XDG_CACHE_HOME") or os.path.join(os.path.expanduser("~"), ".cache")
    return Path(base) / "modqn" / "jax" / machine_key()


def settings(environ: Mapping[str, str], jax_dir: str | None, lock: bool) -> dict[str, object]:
    """The `jax.config` updates to make: none where `MODQN_CACHE_DIR=off` or the user gave JAX a
    cache folder (in code or JAX_COMPILATION_CACHE_DIR); each of JAX's own environment variables
    the user set wins over modqn's value. `lock`: whether JAX can lock the folder (filelock)."""
    chosen = environ.get(ENV, "").strip()
    if chosen.lower() == "off" or jax_dir:
        return {}
    folder = Path(chosen).expanduser() if chosen else default_dir(environ)
    updates: dict[str, object] = {
        "jax_compilation_cache_dir": str(folder),
        "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_S,
    }
    if lock:  # JAX needs filelock for a size bound, and locks only with one
        updates["jax_compilation_cache_max_size"] = MAX_BYTES
    return {k: v for k, v in updates.items() if k.upper() not in environ}


def enable(environ: Mapping[str, str] = os.environ) -> str | None:
    """Turn the cache on as `settings` says, and on a processor with AVX-512 compile for AVX2
    (`AVX512_MAX_ISA`, added to XLA_FLAGS before JAX's backend starts); returns the folder
    modqn set, or None."""
    import jax

    try:
        import filelock  # noqa: F401
    except ImportError:
        lock = False
    else:
        lock = True
    updates = settings(environ, jax.config.jax_compilation_cache_dir, lock)
    path = updates.get("jax_compilation_cache_dir")
    if path is None:
        return None
    try:  # private to the user: whoever can write to the cache can run code in their processes
        Path(path).mkdir(parents=True, exist_ok=True, mode=0o700)
    except OSError:
        return None  # an unwritable home: run without the cache rather than fail
    for name, value in updates.items():
        jax.config.update(name, value)
    if not _backend_started():  # XLA reads XLA_FLAGS once, as the backend starts
        flags = os.environ.get("XLA_FLAGS", "")
        chosen = isa_flags(flags, cpu_flags())
        if chosen != flags:
            os.environ["XLA_FLAGS"] = chosen
    return str(path)


def _backend_started() -> bool:
    from jax._src import xla_bridge

    started = getattr(xla_bridge, "backends_are_initialized", None)
    return started is None or started()
