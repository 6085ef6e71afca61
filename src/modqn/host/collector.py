"""Python's garbage collector in a process of modqn's own: a `modqn` command, or a training
worker of `modqn.host.parallel`.

Such a process holds, until it ends, the objects that importing JAX, Flax, Optax and Orbax
made and the programs it traces, and each of the collector's full collections scans them all
(docs/startup.md, "The collector"). `settle` freezes what the imports made (`gc.freeze`: no
collection scans it again) and makes full collections of the rest rarer. A library's import
does not change its caller's collector: `import modqn` and `modqn.cli.main` leave it alone."""

import gc

FULL_COLLECTION_EVERY = 100
"""A full collection after this many collections of the middle generation (10 by default).
The third threshold of CPython's generational collector; a collector that ignores it keeps
only the freeze."""


def settle() -> None:
    """Import what every command imports, freeze the heap, and make full collections rarer."""
    import flax.linen  # noqa: F401
    import jax  # noqa: F401
    import optax  # noqa: F401
    import orbax.checkpoint  # noqa: F401

    gc.freeze()
    gc.set_threshold(*gc.get_threshold()[:2], FULL_COLLECTION_EVERY)
