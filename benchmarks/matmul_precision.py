"""float32 against bfloat16-input matrix products at the learner's im2col and dense sizes.

On CPUs with bfloat16 matrix units (Intel AMX, for one), XLA runs a product of bfloat16
operands with a float32 result several times faster than the float32 product. This prints
both rates per shape, with the bfloat16 operands given (`bf16`) and cast inside the program
(`bf16 cast`, as a network with float32 parameters and activations would have to), so that
whether mixed precision could pay for the learner can be read off one run.
"""

import argparse
import time

import jax
import jax.numpy as jnp

# (M, K, N) of the matrix products of one update's networks at batch 32, SAME padding:
# the three im2col layers (conv0 after space-to-depth), the first dense layer at batch 32 and
# 96 (three networks' batches), and two of the gradients' products.
SHAPES = (
    (1024, 1024, 1024),
    (5408, 64, 32),
    (1568, 512, 64),
    (1568, 576, 64),
    (32, 3136, 256),
    (96, 3136, 256),
    (576, 1568, 64),
    (1568, 64, 576),
)


def _best_s(fn, *args, repeats: int) -> float:
    jax.block_until_ready(fn(*args))
    best = float("inf")
    for _ in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(fn(*args))
        best = min(best, time.perf_counter() - start)
    return best


def main(repeats: int) -> None:
    f32 = jax.jit(lambda x, y: x @ y)
    bf16 = jax.jit(lambda x, y: jnp.dot(x, y, preferred_element_type=jnp.float32))
    bf16_cast = jax.jit(
        lambda x, y: jnp.dot(
            x.astype(jnp.bfloat16), y.astype(jnp.bfloat16), preferred_element_type=jnp.float32
        )
    )
    key_x, key_y = jax.random.split(jax.random.key(0))
    print(f"{'M x K x N':>18} {'f32':>7} {'bf16':>7} {'bf16 cast':>10}  GFLOP/s")
    for m, k, n in SHAPES:
        x = jax.random.normal(key_x, (m, k))
        y = jax.random.normal(key_y, (k, n))
        gflop = 2 * m * k * n / 1e9
        rates = (
            gflop / _best_s(f32, x, y, repeats=repeats),
            gflop / _best_s(bf16, x.astype(jnp.bfloat16), y.astype(jnp.bfloat16), repeats=repeats),
            gflop / _best_s(bf16_cast, x, y, repeats=repeats),
        )
        print(f"{f'{m} x {k} x {n}':>18} {rates[0]:7.0f} {rates[1]:7.0f} {rates[2]:10.0f}")


if __name__ == "__main__":
    parser = argparse.ArgumentParser(description=__doc__)
    parser.add_argument("--repeats", type=int, default=30, help="timed calls; the best counts")
    main(parser.parse_args().repeats)
