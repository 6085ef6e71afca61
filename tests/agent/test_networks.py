"""Tests for the per-objective dueling networks."""

import dataclasses
import functools

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.networks import (
    ObjectiveNetwork,
    Torso,
    count_flops,
    count_update_flops,
    feature_map_sizes,
    make_network,
    num_features,
)
from modqn.config import NetworkConfig
from modqn.envs.cleaner.cleaner import CLEANER_SPEC


def _obs(batch, seed=0):
    rng = np.random.default_rng(seed)
    return jnp.asarray(rng.integers(0, 256, (batch, 50, 50, 1), dtype=np.uint8))


@functools.cache  # one network, and so one compile of each program, per configuration
def _network(
    padding="VALID", layout="unrolled", conv="im2col", trunk="separate", hidden=16, border=0
):
    config = NetworkConfig(
        padding=padding, hidden=hidden, trunk=trunk, layout=layout, conv=conv, border=border
    )
    return _Jitted(make_network(config, CLEANER_SPEC))


class _Jitted:
    """The network with jitted init and apply (eager convolutions are slow to run op by op)."""

    def __init__(self, network):
        self.network = network
        self.init = jax.jit(network.init)
        self.apply = jax.jit(network.apply, static_argnames="objectives")


@pytest.mark.parametrize(("padding", "trunk"), [("SAME", "separate"), ("VALID", "shared")])
def test_output_shapes(padding, trunk):
    network = _network(padding, trunk=trunk)
    out = network.apply(network.init(jax.random.key(0)), _obs(5))
    assert out.q.shape == (3, 5, 3)
    assert out.decision_value.shape == (3, 5)
    assert out.scaled_decision_value.shape == (3, 5)
    assert bool(jnp.all((out.scaled_decision_value > 0) & (out.scaled_decision_value < 1)))


def test_feature_counts():
    assert feature_map_sizes("SAME") == (13, 7, 7)
    assert feature_map_sizes("VALID") == (11, 4, 2)
    assert num_features("SAME") == 3136
    assert num_features("VALID") == 256
    assert feature_map_sizes("VALID", border=1) == (12, 5, 3)
    assert num_features("VALID", border=1) == 576
    for padding, border, expected in (("SAME", 0, 3136), ("VALID", 0, 256), ("VALID", 1, 576)):
        network = _network(padding, border=border).network
        shapes = jax.eval_shape(network.init, jax.random.key(0))
        assert shapes[0]["network"]["head"]["value_hidden"]["kernel"].shape == (expected, 16)


@pytest.mark.parametrize(("padding", "border"), [("VALID", 0), ("VALID", 1), ("SAME", 0)])
def test_which_pixels_the_networks_see(padding, border):
    """VALID convolutions alone stop at row and column 43: the nearest 6 rows, where the
    agent's body shows its energy, and the rightmost 6 columns never reach the output. A
    border of 1 (and SAME padding) lets every pixel count."""
    network = _network(padding, border=border)
    params = network.init(jax.random.key(0))
    obs = np.asarray(_obs(1))

    def changed_outputs(rows, cols):
        other = obs.copy()
        other[:, rows, cols] = 255 - other[:, rows, cols]
        a, b = network.apply(params, jnp.asarray(obs)), network.apply(params, jnp.asarray(other))
        return not (np.array_equal(a.q, b.q) and np.array_equal(a.decision_value, b.decision_value))

    edge = slice(44, 50)
    sees_edge = (changed_outputs(edge, slice(None)), changed_outputs(slice(None), edge))
    assert sees_edge == ((False, False) if (padding, border) == ("VALID", 0) else (True, True))
    last_seen = slice(43, 44)
    assert changed_outputs(last_seen, slice(None)) and changed_outputs(slice(None), last_seen)


def test_param_format():
    params = _network().init(jax.random.key(0))
    assert isinstance(params, tuple) and len(params) == 3
    for tree in params:
        assert set(tree) == {"network", "scaling"}
        assert float(tree["scaling"]["w"]) == 1.0 and float(tree["scaling"]["b"]) == 0.0
        assert set(tree["network"]) == {"torso", "head"}
    shared = _network(trunk="shared").init(jax.random.key(0))
    assert set(shared) == {"trunk", "heads"} and len(shared["heads"]) == 3
    assert set(shared["heads"][0]) == {"network", "scaling"}


@pytest.mark.parametrize(
    ("padding", "border", "backend", "layout", "conv"),
    [
        ("VALID", 0, "cpu", "unrolled", "mixed"),
        ("VALID", 1, "cpu", "unrolled", "lax"),  # the quick preset
        ("SAME", 0, "cpu", "unrolled", "lax"),  # the paper preset
        ("VALID", 1, "gpu", "unrolled", "flax"),
        ("SAME", 0, "tpu", "unrolled", "flax"),
    ],
)
def test_auto_layout_and_conv_per_backend_and_view(padding, border, backend, layout, conv):
    config = NetworkConfig(padding=padding, border=border)
    network = make_network(config, CLEANER_SPEC, backend=backend)
    assert (network.layout, network.conv) == (layout, conv)
    # A choice made by hand is kept.
    chosen = make_network(dataclasses.replace(config, conv="im2col"), CLEANER_SPEC, backend=backend)
    assert chosen.conv == "im2col"


@pytest.mark.parametrize(
    ("padding", "border", "variants"),
    [
        ("SAME", 0, (("unrolled", "im2col"), ("unrolled", "lax"), ("fused", "flax"))),
        (
            "VALID",
            0,
            (
                ("unrolled", "im2col"),
                ("stacked", "flax"),
                ("unrolled", "mixed"),
                ("fused", "mixed"),
            ),
        ),
        ("VALID", 1, (("unrolled", "lax"), ("unrolled", "mixed"))),
    ],
)
def test_conv_impls_and_layouts_agree(padding, border, variants):
    obs = _obs(2)
    reference = _network(padding, "unrolled", "flax", border=border)
    params = reference.init(jax.random.key(3))
    # Same key, same parameters whatever the convolution kernel and layout.
    for layout, conv in variants:
        other = _network(padding, layout, conv, border=border).init(jax.random.key(3))
        jax.tree.map(np.testing.assert_array_equal, params, other)
    expected = reference.apply(params, obs)
    for layout, conv in variants:
        out = _network(padding, layout, conv, border=border).apply(params, obs)
        for got, want in zip(out, expected, strict=True):
            np.testing.assert_allclose(got, want, rtol=2e-4, atol=2e-4)


def _output_loss(network, params, obs):
    out = network.apply(params, obs)
    return jnp.sum(out.q**2) + jnp.sum(out.decision_value) + jnp.sum(out.scaled_decision_value)


@pytest.mark.parametrize(
    ("padding", "layout", "conv"),
    [
        ("VALID", "unrolled", "mixed"),
        ("VALID", "fused", "im2col"),
        ("VALID", "fused", "mixed"),
        ("SAME", "fused", "flax"),
    ],
)
def test_gradients_agree(padding, layout, conv):
    obs = _obs(3, seed=1)
    reference = _network(padding, "unrolled", "flax")
    params = reference.init(jax.random.key(4))
    grad = jax.jit(jax.grad(_output_loss, argnums=1), static_argnums=0)
    expected = grad(reference.network, params, obs)
    got = grad(_network(padding, layout, conv).network, params, obs)
    for a, b in zip(jax.tree.leaves(got), jax.tree.leaves(expected), strict=True):
        np.testing.assert_allclose(a, b, rtol=1e-3, atol=1e-4)


@pytest.mark.parametrize(
    ("layout", "conv"), [("unrolled", "mixed"), ("stacked", "lax"), ("fused", "flax")]
)
def test_vmapped_over_seeds_equals_each_seed(layout, conv):
    # lax's convolution is unrolled under vmap (a custom batching rule): same values, gradients.
    network = _network(layout=layout, conv=conv).network
    keys = jax.random.split(jax.random.key(5), 2)
    params = jax.jit(jax.vmap(network.init))(keys)
    obs = jnp.stack([_obs(2, seed=2), _obs(2, seed=3)])
    value_and_grad = jax.value_and_grad(functools.partial(_output_loss, network))
    batched = jax.jit(jax.vmap(value_and_grad))(params, obs)
    for seed in range(2):
        one = jax.tree.map(lambda leaf, seed=seed: leaf[seed], params)
        single = jax.jit(value_and_grad)(one, obs[seed])
        for a, b in zip(jax.tree.leaves(batched), jax.tree.leaves(single), strict=True):
            np.testing.assert_allclose(a[seed], b, rtol=1e-4, atol=1e-5)


@pytest.mark.parametrize("layout", ["unrolled", "fused"])
def test_apply_sets_equals_apply(layout):
    network = _network(layout=layout, conv="im2col").network
    init = jax.jit(network.init)
    online, target = init(jax.random.key(6)), init(jax.random.key(7))
    obs = _obs(3)
    both = jax.jit(network.apply_sets, static_argnames="objectives")
    for sets in ((online, target), (target,)):
        for out, params in zip(both(sets, obs), sets, strict=True):
            for got, want in zip(out, jax.jit(network.apply)(params, obs), strict=True):
                np.testing.assert_allclose(got, want, rtol=1e-5, atol=1e-6)
    subset = both((online, target), obs, objectives=(2, 0))
    assert subset[1].q.shape == (2, 3, 3)
    np.testing.assert_allclose(
        subset[1].q, jax.jit(network.apply)(target, obs).q[jnp.array([2, 0])], rtol=1e-5, atol=1e-6
    )


@pytest.mark.parametrize(
    ("trunk", "layout"), [("separate", "stacked"), ("separate", "fused"), ("shared", "unrolled")]
)
def test_objective_subset_equals_rows(trunk, layout):
    network = _network(trunk=trunk, layout=layout)
    params = network.init(jax.random.key(0))
    obs = _obs(3)
    full = network.apply(params, obs)
    sub = network.apply(params, obs, objectives=(2, 0))
    for got, want in zip(sub, full, strict=True):
        np.testing.assert_allclose(got, want[jnp.array([2, 0])], rtol=1e-5, atol=1e-5)
    assert network.apply(params, obs, objectives=(1,)).q.shape == (1, 3, 3)
    # Different objectives have different initial networks.
    assert not np.allclose(full.q[0], full.q[1])


def test_keys():
    network = _network()
    a = network.init(jax.random.key(0))
    b = network.init(jax.random.key(0))
    c = network.init(jax.random.key(1))
    jax.tree.map(np.testing.assert_array_equal, a, b)
    kernel = lambda p: p[0]["network"]["torso"]["conv0"]["kernel"]
    assert not np.allclose(kernel(a), kernel(c))


def test_input_scaled_to_unit_interval():
    network = _network()
    params = network.init(jax.random.key(0))
    black = network.apply(params, jnp.zeros((1, 50, 50, 1), jnp.uint8))
    # All-zero input: every conv output is its bias (zeros), so Q is the head's bias-only value.
    white = network.apply(params, jnp.full((1, 50, 50, 1), 255, jnp.uint8))
    assert np.allclose(black.q, 0.0) and np.allclose(black.decision_value, 0.0)
    # 255 is exactly 1.0: each objective's module applied to an all-ones float input.
    module = ObjectiveNetwork(Torso("VALID", network.network.conv), 16, 3)
    ones = jnp.ones((1, 50, 50, 1), jnp.float32)
    for i in range(3):
        q, decision_value = jax.jit(module.apply)({"params": params[i]["network"]}, ones)
        np.testing.assert_allclose(white.q[i], q, rtol=1e-5, atol=1e-6)
        np.testing.assert_allclose(white.decision_value[i], decision_value, rtol=1e-5, atol=1e-6)


def test_flop_counts():
    same = count_flops(NetworkConfig(padding="SAME"))
    valid = count_flops(NetworkConfig(padding="VALID"))
    conv = 2 * (11 * 11 * 64 * 32 + 4 * 4 * 16 * 32 * 64 + 2 * 2 * 9 * 64 * 64)
    assert valid == conv + 2 * 2 * 256 * 128 + 2 * 128 * 5
    assert same == pytest.approx(9.12e6, rel=1e-3)
    assert valid == pytest.approx(1.97e6, rel=1e-3)
    bordered = count_flops(NetworkConfig(padding="VALID", border=1))
    conv = 2 * (12 * 12 * 64 * 32 + 5 * 5 * 16 * 32 * 64 + 3 * 3 * 9 * 64 * 64)
    assert bordered == conv + 2 * 2 * 576 * 128 + 2 * 128 * 5


@pytest.mark.parametrize("trunk", ["separate", "shared"])
def test_init_has_flaxs_lecun_normal_kernels_and_zero_biases(trunk):
    net = make_network(NetworkConfig(padding="VALID", hidden=64, trunk=trunk), CLEANER_SPEC)
    ours = jax.jit(net.init)(jax.random.key(0))
    reference = net._objective_module() if trunk == "separate" else net._torso()
    obs = jnp.zeros((1, 50, 50, 1))
    flax_params = jax.jit(reference.init)(jax.random.key(1), obs)["params"]
    mine = ours[0]["network"] if trunk == "separate" else ours["trunk"]
    assert jax.tree.structure(mine) == jax.tree.structure(flax_params)
    for (path, a), b in zip(
        jax.tree_util.tree_flatten_with_path(mine)[0], jax.tree.leaves(flax_params), strict=True
    ):
        assert a.shape == b.shape and a.dtype == b.dtype
        if path[-1].key == "bias":
            assert not np.any(np.asarray(a))
        else:  # LeCun normal: standard deviation 1 / sqrt(fan_in), within sampling error
            expected = (a.size // a.shape[-1]) ** -0.5
            assert abs(float(jnp.std(a)) / expected - 1) < 0.15, jax.tree_util.keystr(path)
            assert float(jnp.max(jnp.abs(a))) <= 2 * expected / 0.87962566103423978 + 1e-6


@pytest.mark.parametrize(
    "network",
    [
        NetworkConfig(padding="VALID"),
        NetworkConfig(padding="VALID", border=1),
        NetworkConfig(padding="VALID", border=2, trunk="shared", hidden=32),
    ],
    ids=["valid", "border-1", "shared-trunk"],
)
def test_update_flop_count_matches_xlas_own(network):
    """The bench's FLOPs per update, counted from the layer shapes, against XLA's cost
    analysis of the update program, which also counts the elementwise, loss and optimiser
    arithmetic (1 to 2% more here), and skips no computed product: with VALID padding no tap
    falls on padding, so the two counts must agree, and ours must not be the larger."""
    from modqn.agent.learner import init_learner, make_update
    from modqn.apps.bench.train_bench import _batch
    from modqn.config import Config

    config = Config(network=dataclasses.replace(network, conv="flax"))
    net = make_network(config.network, CLEANER_SPEC)
    state = jax.jit(functools.partial(init_learner, config, net))(jax.random.key(0))
    lowered = jax.jit(make_update(config, net)).lower(state, _batch(jax.random.key(1), 32))
    ours = count_update_flops(config.network, 32)
    assert 1.0 <= lowered.cost_analysis()["flops"] / ours <= 1.03
