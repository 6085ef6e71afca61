"""Tests for the convolution kernels: every one computes `nn.Conv`'s maths.

The kernels under test run jitted (as in training): run eagerly, each of an im2col's many slices
would compile on its own."""

import re

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.conv import conv2d, conv_gradients, im2col_conv, layer_conv


def _lax(x, w, b, stride, padding):
    numbers = ("NHWC", "HWIO", "NHWC")
    return (
        jax.lax.conv_general_dilated(x, w, (stride, stride), padding, dimension_numbers=numbers) + b
    )


def _inputs(kernel, seeds=None, seed=1):
    rng = np.random.default_rng(seed)
    lead = () if seeds is None else (seeds,)
    x = jnp.asarray(rng.normal(size=(*lead, 2, 13, 13, 3)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(*lead, kernel, kernel, 3, 5)), jnp.float32)
    b = jnp.asarray(rng.normal(size=(*lead, 5)), jnp.float32)
    return x, w, b


@pytest.mark.parametrize("padding", ["SAME", "VALID"])
@pytest.mark.parametrize(("kernel", "stride"), [(8, 4), (4, 2), (3, 1)])
def test_im2col_conv_matches_lax(padding, kernel, stride):
    x, w, b = _inputs(kernel)
    np.testing.assert_allclose(
        jax.jit(im2col_conv, static_argnums=(3, 4))(x, w, b, (stride, stride), padding),
        _lax(x, w, b, stride, padding),
        rtol=1e-4,
        atol=1e-4,
    )


@pytest.mark.parametrize("conv", ["im2col", "lax"])
@pytest.mark.parametrize("padding", ["SAME", "VALID"])
@pytest.mark.parametrize(("kernel", "stride"), [(8, 4), (3, 1)])
def test_gradients_match_lax(conv, padding, kernel, stride):
    x, w, b = _inputs(kernel)

    def loss(fn):
        return lambda *p: jnp.sum(jnp.sin(fn(*p)))

    ours = jax.grad(
        loss(lambda x, w, b: conv2d(x, w, b, (stride, stride), padding, conv)), (0, 1, 2)
    )
    reference = jax.grad(loss(lambda x, w, b: _lax(x, w, b, stride, padding)), (0, 1, 2))
    for got, want in zip(jax.jit(ours)(x, w, b), reference(x, w, b), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-4, atol=1e-4)


def test_lax_conv_vmapped_over_seeds_equals_each_seed():
    x, w, b = _inputs(4, seeds=3)

    def f(x, w, b):
        return conv2d(x, w, b, (2, 2), "VALID", "lax")

    def g(x, w, b):
        return jax.grad(lambda w: jnp.sum(f(x, w, b) ** 2))(w)

    out, grads = jax.jit(jax.vmap(f))(x, w, b), jax.jit(jax.vmap(g))(x, w, b)
    for i in range(3):
        np.testing.assert_allclose(out[i], _lax(x[i], w[i], b[i], 2, "VALID"), rtol=1e-5, atol=1e-5)
        np.testing.assert_allclose(grads[i], g(x[i], w[i], b[i]), rtol=1e-5, atol=1e-4)


def test_mixed_is_lax_for_strided_layers_and_im2col_for_stride_one():
    assert [layer_conv("mixed", s) for s in (4, 2, 1)] == ["lax", "lax", "im2col"]
    assert layer_conv("flax", 1) == "flax"


@pytest.mark.parametrize("padding", ["SAME", "VALID"])
@pytest.mark.parametrize(
    ("size", "kernel", "stride"),
    [(50, 8, 4), (13, 4, 2), (11, 4, 2), (7, 3, 1), (12, 5, 3), ((13, 11), (4, 3), (2, 1))],
)
def test_conv_gradients_are_autodiffs(padding, size, kernel, stride):
    size, kernel, stride = (np.broadcast_to(v, 2).tolist() for v in (size, kernel, stride))
    rng = np.random.default_rng(sum(size) + sum(kernel))
    x = jnp.asarray(rng.normal(size=(2, *size, 3)), jnp.float32)
    w = jnp.asarray(rng.normal(size=(*kernel, 3, 4)), jnp.float32)
    b = jnp.zeros(4)
    numbers = ("NHWC", "HWIO", "NHWC")

    def conv(x, w, b):
        return jax.lax.conv_general_dilated(x, w, stride, padding, dimension_numbers=numbers) + b

    out, vjp = jax.vjp(conv, x, w, b)
    g = jnp.asarray(rng.normal(size=out.shape), jnp.float32)
    ours = jax.jit(conv_gradients, static_argnums=(3, 4))(x, w, g, tuple(stride), padding)
    for got, want in zip(ours, vjp(g), strict=True):
        np.testing.assert_allclose(got, want, rtol=1e-6, atol=1e-5)
    with pytest.raises(AssertionError, match="cotangent"):
        conv_gradients(x, w, g[:, 1:], stride, padding)


def test_lax_kernel_gradients_stay_canonical_inside_a_scan():
    # XLA's CPU backend runs autodiff's (feature-major) convolution gradients several times
    # slower inside loops; the lax kernel's gradients are canonical NHWC/HWIO convolutions.
    # Seeds vmapped around the scan, as in training.
    x, w, b = _inputs(4, seeds=2)

    def train(x, w, b):
        def step(w, _):
            grad = jax.grad(lambda w: jnp.sum(conv2d(x, w, b, (2, 2), "SAME", "lax") ** 2))(w)
            return w - 1e-3 * grad, None

        return jax.lax.scan(step, w, None, length=2)[0]

    def labels(fn, *args):
        text = jax.jit(fn).lower(*args).as_text("hlo")
        assert "feature_group_count" not in text  # one convolution per seed, never grouped
        return set(re.findall(r"dim_labels=([\w>-]+)", text))

    assert labels(jax.vmap(train), x, w, b) == {"b01f_01io->b01f"}
    nested = [jnp.stack([a, a]) for a in (x, w, b)]  # e.g. stacked objectives inside seeds
    assert labels(jax.vmap(jax.vmap(train)), *nested) == {"b01f_01io->b01f"}
    x, w, b = x[0], w[0], b[0]
    autodiff = labels(
        lambda w: jax.lax.scan(
            lambda w, _: (w - jax.grad(lambda w: jnp.sum(_lax(x, w, b, 2, "SAME") ** 2))(w), None),
            w,
            None,
            length=2,
        )[0],
        w,
    )
    assert autodiff != {"b01f_01io->b01f"}  # the form this kernel avoids
