"""The persistent compilation cache that `import modqn` turns on: where, when not, shared."""

import os
import stat
import subprocess
import sys
from pathlib import Path

from modqn.compile_cache import (
    AVX512_MAX_ISA,
    ENV,
    MAX_BYTES,
    MIN_COMPILE_S,
    default_dir,
    isa_flags,
    machine_key,
    settings,
)


def test_the_users_cache_folder_unless_moved_off_or_set_by_the_user():
    home = os.path.expanduser("~")
    key = machine_key()
    assert default_dir({}) == Path(home) / ".cache" / "modqn" / "jax" / key
    assert default_dir({"XDG_CACHE_HOME": "/x"}) == Path("/x/modqn/jax") / key
    assert len(key) == 12 and key == machine_key()  # one folder per processor kind
    assert settings({"XDG_CACHE_HOME": "/x"}, None, lock=True) == {
        "jax_compilation_cache_dir": f"/x/modqn/jax/{key}",
        "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_S,
        "jax_compilation_cache_max_size": MAX_BYTES,
    }
    moved = settings({ENV: "/y/c", "XDG_CACHE_HOME": "/x"}, None, lock=False)
    assert moved == {
        "jax_compilation_cache_dir": "/y/c",
        "jax_persistent_cache_min_compile_time_secs": MIN_COMPILE_S,
    }  # without filelock, no size bound: JAX refuses one
    assert settings({ENV: "off"}, None, lock=True) == {}
    assert settings({ENV: "OFF"}, None, lock=True) == {}
    assert settings({}, "/users/own", lock=True) == {}  # a folder the user gave JAX is theirs
    own_threshold = {"JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"}
    assert "jax_persistent_cache_min_compile_time_secs" not in settings(own_threshold, None, True)


def test_avx512_processors_compile_for_avx2_unless_the_user_chose():
    assert AVX512_MAX_ISA == "--xla_cpu_max_isa=AVX2"
    avx512 = {"sse2", "avx2", "avx512f", "avx512vl"}
    assert isa_flags("", avx512) == AVX512_MAX_ISA
    assert isa_flags("--xla_dump_to=/x", avx512) == f"--xla_dump_to=/x {AVX512_MAX_ISA}"
    assert isa_flags("--xla_cpu_max_isa=AVX512", avx512) == "--xla_cpu_max_isa=AVX512"
    assert isa_flags("--xla_dump_to=/x", {"sse2", "avx2"}) == "--xla_dump_to=/x"
    assert isa_flags("", set()) == ""  # no /proc/cpuinfo: nothing known, nothing added


# Where modqn sets the cache, it sets the flag before JAX's backend starts, and not after
# (a started backend compiles as it started: the flag would change the cache's keys only).
_ENABLE = """
import os, jax
import modqn.compile_cache as c
c.cpu_flags = lambda: {"avx2", "avx512f"}
jax.config.update("jax_compilation_cache_dir", None)
c.enable()
print(os.environ.get("XLA_FLAGS", ""))
jax.config.update("jax_compilation_cache_dir", None)
os.environ["XLA_FLAGS"] = "--xla_dump_to=/x"
jax.devices()
c.enable()
print(os.environ["XLA_FLAGS"])
"""


def test_the_isa_flag_is_set_before_the_backend_starts(tmp_path):
    env = dict(os.environ, **{ENV: str(tmp_path / "cache")}, XLA_FLAGS="--xla_dump_to=/y")
    env.pop("JAX_COMPILATION_CACHE_DIR", None)
    out = subprocess.run(
        [sys.executable, "-c", _ENABLE], env=env, capture_output=True, text=True, timeout=120
    )
    assert out.returncode == 0, out.stderr
    assert out.stdout.splitlines() == [f"--xla_dump_to=/y {AVX512_MAX_ISA}", "--xla_dump_to=/x"]


# Each process compiles one program and says how many programs it loaded from the cache; one
# that read a damaged entry fails (JAX would warn and compile).
_PROCESS = """
import warnings
import jax
hits = []
jax.monitoring.register_event_listener(
    lambda event, **_: hits.append(1) if event == "/jax/compilation_cache/cache_hits" else None)
warnings.filterwarnings("error", ".*persistent compilation cache")
import modqn
print(jax.config.jax_compilation_cache_dir, flush=True)
jax.jit(lambda x: jax.numpy.sin(x) * 3 + 1)(jax.numpy.arange(7.0)).block_until_ready()
print(len(hits))
"""


def test_processes_sharing_the_cache_store_and_load_its_programs(tmp_path):
    folder = tmp_path / "cache"
    env = dict(os.environ, **{ENV: str(folder), "JAX_PERSISTENT_CACHE_MIN_COMPILE_TIME_SECS": "0"})
    env.pop("JAX_COMPILATION_CACHE_DIR", None)

    def start():
        return subprocess.Popen(
            [sys.executable, "-c", _PROCESS], env=env, stdout=subprocess.PIPE, text=True
        )

    together = [start(), start()]  # both compile and write the same entry at once
    outputs = [p.communicate(timeout=300)[0].split() for p in together]
    assert [p.returncode for p in together] == [0, 0]
    assert all(out[0] == str(folder) for out in outputs)
    assert stat.S_IMODE(folder.stat().st_mode) == 0o700
    assert any(p.name.endswith("-cache") for p in folder.iterdir())
    later = subprocess.Popen(
        [sys.executable, "-c", _PROCESS], env=env, stdout=subprocess.PIPE, stderr=subprocess.PIPE
    )
    out, err = later.communicate(timeout=300)
    assert later.returncode == 0 and int(out.split()[1]) >= 1, out  # loaded, not compiled
    # No false alarm on loading (on AVX-512, XLA's own tuning features made one: AVX512_MAX_ISA)
    assert b"cpu_aot_loader" not in err, err.decode()[:2000]

    off = subprocess.run(
        [sys.executable, "-c", _PROCESS],
        env=dict(env, **{ENV: "off"}),
        capture_output=True,
        text=True,
        timeout=300,
        check=True,
    )
    assert off.stdout.split() == ["None", "0"]
