"""The convolution kernels of the objective networks' torso, all with `nn.Conv`'s maths and
parameters: flax's own, im2col (strided slices times one matmul), lax's convolution run once
per seed under `jax.vmap`, and "mixed" (lax for strided layers, im2col for stride 1)."""

from __future__ import annotations

import functools
from collections.abc import Callable, Sequence

import flax.linen as nn
import jax
import jax.numpy as jnp
from jax import lax


def im2col_conv(
    x: jax.Array, kernel: jax.Array, bias: jax.Array, strides: Sequence[int], padding: str
) -> jax.Array:
    """2-D convolution as strided-slice patches times one matmul; same maths as `nn.Conv`.

    x [B, H, W, C], kernel [KH, KW, C, F], bias [F] -> [B, OH, OW, F].
    """
    kh, kw, cin, cout = kernel.shape
    sh, sw = strides
    pads = lax.padtype_to_pads(x.shape[1:3], (kh, kw), (sh, sw), padding)
    x = jnp.pad(x, ((0, 0), *pads, (0, 0)))
    oh = (x.shape[1] - kh) // sh + 1
    ow = (x.shape[2] - kw) // sw + 1
    if (sh, sw) != (1, 1) and kh % sh == 0 and kw % sw == 0:
        # Space-to-depth: a KxK stride-s convolution is a (K/s)x(K/s) stride-1 convolution of
        # the image folded into sxs blocks, so far fewer slices (conv0: 4 instead of 64).
        batch = x.shape[0]
        bh, bw = oh - 1 + kh // sh, ow - 1 + kw // sw
        x = x[:, : bh * sh, : bw * sw, :].reshape(batch, bh, sh, bw, sw, cin)
        x = x.transpose(0, 1, 3, 2, 4, 5).reshape(batch, bh, bw, sh * sw * cin)
        kernel = kernel.reshape(kh // sh, sh, kw // sw, sw, cin, cout)
        kernel = kernel.transpose(0, 2, 1, 3, 4, 5).reshape(kh // sh, kw // sw, -1, cout)
        kh, kw, cin, sh, sw = kh // sh, kw // sw, sh * sw * cin, 1, 1
    patches = [
        x[:, i : i + sh * (oh - 1) + 1 : sh, j : j + sw * (ow - 1) + 1 : sw, :]
        for i in range(kh)
        for j in range(kw)
    ]
    # Feature order (i, j, c) matches kernel.reshape(KH * KW * C, F).
    patches = jnp.concatenate(patches, axis=-1)
    return patches @ kernel.reshape(kh * kw * cin, cout) + bias


def _unrolled_vmap(function: Callable) -> Callable:
    """`function`, except that `jax.vmap` of it calls it once per element (a Python loop),
    under nested vmaps too (each element is a call of the same unrolled function)."""
    custom = jax.custom_batching.custom_vmap(function)

    @custom.def_vmap
    def rule(axis_size, in_batched, *args):
        outs = [
            custom(
                *(arg[i] if batched else arg for arg, batched in zip(args, in_batched, strict=True))
            )
            for i in range(axis_size)
        ]
        out = jax.tree.map(lambda *leaves: jnp.stack(leaves), *outs)
        return out, jax.tree.map(lambda _: True, out)

    return custom


_NHWC = ("NHWC", "HWIO", "NHWC")


def _conv(x, kernel, padding, lhs_dilation=(1, 1), rhs_dilation=(1, 1), strides=(1, 1)):
    return lax.conv_general_dilated(
        x, kernel, strides, padding, lhs_dilation, rhs_dilation, dimension_numbers=_NHWC
    )


def conv_gradients(
    x: jax.Array, kernel: jax.Array, g: jax.Array, strides: Sequence[int], padding: str
) -> tuple[jax.Array, jax.Array, jax.Array]:
    """(dx, dkernel, dbias) of lax's convolution of x [B, H, W, C] with kernel [KH, KW, C, F]
    (strides, padding "SAME" or "VALID"), plus a bias [F], for the cotangent g [B, OH, OW, F].

    The same convolutions as autodiff's, written in the canonical (NHWC, HWIO) form: XLA's
    CPU backend rewrites autodiff's form (feature-major operands) into this one only outside
    loops, so inside a `lax.scan` (the training loop) autodiff's gradients run several times
    slower. dx is the transposed convolution (g dilated by the stride, the kernel flipped,
    in and out channels swapped); dkernel correlates x, channels as the batch, with g
    dilated by the stride, the batch contracted as the feature.
    """
    kh, kw, _, features = kernel.shape
    in_size = x.shape[1:3]
    pads = lax.padtype_to_pads(in_size, (kh, kw), strides, padding)
    expected, dx_pads, dk_pads = [], [], []
    for size, k, s, (lo, hi) in zip(in_size, (kh, kw), strides, pads, strict=True):
        out = (size + lo + hi - k) // s + 1
        before = k - 1 - lo
        expected.append(out)
        dx_pads.append((before, size + k - 1 - (s * (out - 1) + 1) - before))
        dk_pads.append((lo, k + s * (out - 1) - size - lo))
    assert g.shape == (x.shape[0], *expected, features), f"cotangent {g.shape}, output {expected}"
    flipped = jnp.flip(kernel, (0, 1)).transpose(0, 1, 3, 2)
    dx = _conv(g, flipped, dx_pads, lhs_dilation=tuple(strides))
    x_t, g_t = x.transpose(3, 1, 2, 0), g.transpose(1, 2, 0, 3)
    dk = _conv(x_t, g_t, dk_pads, rhs_dilation=tuple(strides))
    return dx, dk.transpose(1, 2, 0, 3), g.sum((0, 1, 2))


@functools.cache
def _lax_conv(strides: tuple[int, int], padding: str) -> Callable:
    """lax's convolution (x, kernel, bias) -> [B, OH, OW, F], gradients by `conv_gradients`,
    forward and gradients unrolled under `jax.vmap`: vmapping lax's convolution over kernels
    (seeds) makes it a grouped convolution, which XLA's CPU backend runs several times slower
    than one per seed."""

    def forward(x, kernel, bias):
        return _conv(x, kernel, padding, strides=strides) + bias

    def backward(x, kernel, bias, g):
        return conv_gradients(x, kernel, g, strides, padding)

    forward_unrolled, backward_unrolled = _unrolled_vmap(forward), _unrolled_vmap(backward)

    @jax.custom_vjp
    def conv(x, kernel, bias):
        return forward_unrolled(x, kernel, bias)

    conv.defvjp(
        lambda *args: (forward_unrolled(*args), args),
        lambda args, g: backward_unrolled(*args, g),
    )
    return conv


def conv2d(
    x: jax.Array,
    kernel: jax.Array,
    bias: jax.Array,
    strides: Sequence[int],
    padding: str,
    conv: str,
) -> jax.Array:
    """`nn.Conv`'s maths on explicit parameters: `im2col_conv` for conv "im2col", else lax's
    convolution (unrolled under `jax.vmap`)."""
    if conv == "im2col":
        return im2col_conv(x, kernel, bias, strides, padding)
    return _lax_conv(tuple(strides), padding)(x, kernel, bias)


class KernelConv(nn.Module):
    """Drop-in for `nn.Conv` (same parameter names, shapes and initialisers) computed by
    `conv2d` with `kernel` "lax" (unrolled under vmap) or "im2col"."""

    features: int
    kernel_size: tuple[int, int]
    strides: tuple[int, int]
    padding: str
    kernel: str

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        shape = (*self.kernel_size, x.shape[-1], self.features)
        kernel = self.param("kernel", nn.initializers.lecun_normal(), shape)
        bias = self.param("bias", nn.initializers.zeros_init(), (self.features,))
        return conv2d(x, kernel, bias, self.strides, self.padding, self.kernel)


def layer_conv(conv: str, stride: int) -> str:
    """The kernel of one layer: "mixed" is lax's convolution for the strided layers and
    im2col for the stride-1 layer (faster there with VALID padding, docs/performance.md)."""
    if conv == "mixed":
        return "lax" if stride > 1 else "im2col"
    return conv
