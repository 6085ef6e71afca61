"""Per-objective dueling DQNs with a decision-value output (section "MODQN-DV implementation")."""

from __future__ import annotations

import dataclasses
from collections.abc import Sequence
from typing import Any, NamedTuple

import chex
import flax.linen as nn
import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.conv import KernelConv, conv2d, layer_conv
from modqn.agent.scalarization import scaled_decision_value
from modqn.config import ConfigError, NetworkConfig
from modqn.envs.protocol import EnvSpec

Params = Any

# The paper's convolutional stack (the baselines defaults): (features, kernel, stride).
CONV_LAYERS: tuple[tuple[int, int, int], ...] = ((32, 8, 4), (64, 4, 2), (64, 3, 1))

# Chosen by measurement (`modqn bench train`, docs/performance.md); others use "flax".
# Keyed by (backend, padding, whether the view has a border). On XLA CPU lax's convolution wins
# for the strided layers, and with VALID padding on the bare view im2col for the stride-1 layer
# on its 4x4 input ("mixed"); with a border (maps 12, 5, 3) lax's wins for all three
# (docs/performance.md, "The convolution of a view with a border"). "lax" is flax's Conv
# unrolled per seed under vmap (flax's Conv turns into a slow grouped convolution). Fusing the
# networks ("fused") measured no faster than unrolled.
_AUTO_CONV = {
    ("cpu", "VALID", False): "mixed",
    ("cpu", "VALID", True): "lax",
    ("cpu", "SAME", False): "lax",
    ("cpu", "SAME", True): "lax",
}
_AUTO_LAYOUT = {"cpu": "unrolled"}


class NetworkOutput(NamedTuple):
    """Outputs of the objective networks for a batch of observations."""

    q: jax.Array  # [O, B, A] Q_i(s, a)
    decision_value: jax.Array  # [O, B] raw decision value D_i(s)
    scaled_decision_value: jax.Array  # [O, B] d_i = sigmoid(w_i * (D_i + b_i)) in (0, 1)


class Torso(nn.Module):
    """Three convolutions with ReLU, no pooling, flattened: [B, H, W, C] in [0, 1] -> [B, F].

    H and W include the border (`Network.network_input`)."""

    padding: str
    conv: str  # "flax" | "im2col" | "lax" | "mixed"

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for index, (features, size, stride) in enumerate(CONV_LAYERS):
            kwargs = dict(
                features=features,
                kernel_size=(size, size),
                strides=(stride, stride),
                padding=self.padding,
                name=f"conv{index}",
            )
            kernel = layer_conv(self.conv, stride)
            if kernel == "flax":
                x = nn.relu(nn.Conv(**kwargs)(x))
            else:
                x = nn.relu(KernelConv(**kwargs, kernel=kernel)(x))
        return x.reshape(x.shape[0], -1)


class MlpTorso(nn.Module):
    """The torso for vector observations: dense layers with ReLU, [B, F_in] -> [B, F]."""

    sizes: tuple[int, ...]

    @nn.compact
    def __call__(self, x: jax.Array) -> jax.Array:
        for index, size in enumerate(self.sizes):
            x = nn.relu(nn.Dense(size, name=f"dense{index}")(x))
        return x


def make_torso(network_config: NetworkConfig, image: bool, conv: str) -> nn.Module:
    """The convolutional stack for images, the MLP for vectors (`EnvSpec.is_image`)."""
    if image:
        return Torso(network_config.padding, conv)
    return MlpTorso(network_config.mlp)


def dueling_q(value: jax.Array, advantage: jax.Array) -> jax.Array:
    """The dueling architecture's Q(s, a) = V(s) + A(s, a) - mean_a A(s, a) (section
    "MODQN-DV implementation": dueling double DQNs). value [B, 1], advantage [B, A] -> [B, A]."""
    return value + advantage - advantage.mean(axis=-1, keepdims=True)


class DuelingHead(nn.Module):
    """Dueling streams (`dueling_q`); D is one linear output on the state-value stream's hidden
    layer (section "MODQN-DV implementation"). Returns q [B, A] and the raw decision value D [B].
    """

    hidden: int
    num_actions: int

    @nn.compact
    def __call__(self, features: jax.Array) -> tuple[jax.Array, jax.Array]:
        value_hidden = nn.relu(nn.Dense(self.hidden, name="value_hidden")(features))
        value = nn.Dense(1, name="value")(value_hidden)
        decision_value = nn.Dense(1, name="decision_value")(value_hidden)[:, 0]
        advantage_hidden = nn.relu(nn.Dense(self.hidden, name="advantage_hidden")(features))
        advantage = nn.Dense(self.num_actions, name="advantage")(advantage_hidden)
        return dueling_q(value, advantage), decision_value


class ObjectiveNetwork(nn.Module):
    """One objective's DQN: torso then dueling head."""

    torso: nn.Module
    hidden: int
    num_actions: int

    @nn.compact
    def __call__(self, x: jax.Array) -> tuple[jax.Array, jax.Array]:
        features = self.torso(x)
        return DuelingHead(self.hidden, self.num_actions, name="head")(features)


def fused_objective_networks(
    networks: Sequence[Params], x: jax.Array, padding: str, conv: str
) -> tuple[jax.Array, jax.Array]:
    """G objective networks on one batch: the same maths as G `ObjectiveNetwork`s, fewer ops.

    Every network sees the same x, so the first convolution is one convolution with the G
    kernels concatenated (G x 32 output channels); each head's two hidden stream layers are
    one layer with their kernels concatenated. networks: G `ObjectiveNetwork` params;
    x [B, S, S, 1] in [0, 1] (S = 50 + 2 x border) -> q [G, B, A], raw decision value D [G, B].
    """
    (features0, size0, stride0), *later = CONV_LAYERS

    def concat(layer: str, leaf: str) -> jax.Array:
        return jnp.concatenate([n["torso"][layer][leaf] for n in networks], axis=-1)

    strides0 = (stride0, stride0)
    conv0 = layer_conv(conv, stride0)
    h = nn.relu(
        conv2d(x, concat("conv0", "kernel"), concat("conv0", "bias"), strides0, padding, conv0)
    )
    outputs = []
    for g, network in enumerate(networks):
        hg = h[..., g * features0 : (g + 1) * features0]
        for index, (_, _, stride) in enumerate(later, start=1):
            layer = network["torso"][f"conv{index}"]
            hg = nn.relu(
                conv2d(
                    hg,
                    layer["kernel"],
                    layer["bias"],
                    (stride, stride),
                    padding,
                    layer_conv(conv, stride),
                )
            )
        hg = hg.reshape(hg.shape[0], -1)
        head = network["head"]
        value_hidden, advantage_hidden = head["value_hidden"], head["advantage_hidden"]
        hidden = value_hidden["kernel"].shape[-1]
        kernel = jnp.concatenate([value_hidden["kernel"], advantage_hidden["kernel"]], axis=-1)
        bias = jnp.concatenate([value_hidden["bias"], advantage_hidden["bias"]])
        streams = nn.relu(hg @ kernel + bias)
        value_h, advantage_h = streams[:, :hidden], streams[:, hidden:]
        value = value_h @ head["value"]["kernel"] + head["value"]["bias"]
        decision_value = value_h @ head["decision_value"]["kernel"] + head["decision_value"]["bias"]
        advantage = advantage_h @ head["advantage"]["kernel"] + head["advantage"]["bias"]
        outputs.append((dueling_q(value, advantage), decision_value[:, 0]))
    return jnp.stack([q for q, _ in outputs]), jnp.stack([d for _, d in outputs])


def _init_scaling() -> dict:
    # The reference's d = sigmoid(w * (D + b)) starts at w = 1, b = 0 (alpha = 0, beta = 1).
    return {"w": jnp.ones((), jnp.float32), "b": jnp.zeros((), jnp.float32)}


def _init_flax_params(module: nn.Module, key: jax.Array, x: jax.Array) -> Params:
    """`module.init(key, x)["params"]` in distribution: kernels LeCun normal (flax's default:
    a normal truncated at 2 standard deviations, variance 1 / fan_in), biases zero.

    All kernels come from one truncated-normal draw, sliced per layer: flax draws one per
    layer, and each draw is a random-number kernel of its own to compile (about 5 of the 6 s
    it took to compile the three networks' init on CPU).
    """
    abstract = jax.eval_shape(module.init, key, x)["params"]
    paths_leaves, treedef = jax.tree_util.tree_flatten_with_path(abstract)
    named = [(path[-1].key, leaf) for path, leaf in paths_leaves]
    unknown = sorted({name for name, _ in named} - {"kernel", "bias"})
    if unknown:
        raise ValueError(f"parameters {unknown} have no initializer here (kernel or bias only)")
    total = sum(leaf.size for name, leaf in named if name == "kernel")
    draw = jax.random.truncated_normal(key, -2.0, 2.0, (total,), jnp.float32)
    leaves, offset = [], 0
    for name, leaf in named:
        if name == "bias":
            leaves.append(jnp.zeros(leaf.shape, leaf.dtype))
            continue
        fan_in = leaf.size // leaf.shape[-1]
        stddev = (1.0 / fan_in) ** 0.5 / 0.87962566103423978  # flax's variance_scaling
        leaves.append((draw[offset : offset + leaf.size] * stddev).reshape(leaf.shape))
        offset += leaf.size
    return jax.tree.unflatten(treedef, leaves)


def _stack(trees: Sequence[Params]) -> Params:
    return jax.tree.map(lambda *leaves: jnp.stack(leaves), *trees)


@dataclasses.dataclass(frozen=True)
class Network:
    """The objective networks of MODQN-DV; hashable, so it can be closed over by `jax.jit`.

    Parameters (the canonical format, relied on by checkpoints and module swapping):
    trunk "separate": a tuple, one `{"network": ..., "scaling": {"w": (), "b": ()}}` per
    objective; trunk "shared": `{"trunk": ..., "heads": (one {"network", "scaling"} each)}`.
    """

    config: NetworkConfig
    num_objectives: int
    num_actions: int
    layout: str  # resolved: "unrolled" | "stacked" | "fused"
    conv: str  # resolved: "flax" | "im2col" | "lax" | "mixed"
    observation_shape: tuple[int, ...]
    observation_dtype: str  # "uint8" images (scaled to [0, 1]) or "float32"
    objectives: tuple[str, ...]  # short names, one module each

    @property
    def is_image(self) -> bool:
        return len(self.observation_shape) == 3

    def _objective_module(self) -> ObjectiveNetwork:
        return ObjectiveNetwork(self._torso(), self.config.hidden, self.num_actions)

    def _torso(self) -> nn.Module:
        return make_torso(self.config, self.is_image, self.conv)

    def _head(self) -> DuelingHead:
        return DuelingHead(self.config.hidden, self.num_actions)

    def network_input(self, obs: jax.Array) -> jax.Array:
        """Observations [B, *observation_shape] -> float32: uint8 images scaled to [0, 1] with
        `border` zeros around them, float observations as they are."""
        if self.observation_dtype == "uint8":
            x = obs.astype(jnp.float32) / 255.0
        else:
            x = obs.astype(jnp.float32)
        border = self.config.border if self.is_image else 0
        return jnp.pad(x, ((0, 0), (border, border), (border, border), (0, 0))) if border else x

    def init(self, key: jax.Array) -> Params:
        """Fresh parameters; the same key gives the same parameters for every layout and conv."""
        dummy = self.network_input(
            jnp.zeros((1, *self.observation_shape), jnp.dtype(self.observation_dtype))
        )
        keys = jax.random.split(key, self.num_objectives + 1)
        if self.config.trunk == "separate":
            module = self._objective_module()
            return tuple(
                {"network": _init_flax_params(module, keys[i], dummy), "scaling": _init_scaling()}
                for i in range(self.num_objectives)
            )
        torso = self._torso()
        trunk = _init_flax_params(torso, keys[-1], dummy)
        features = torso.apply({"params": trunk}, dummy)
        head = self._head()
        heads = tuple(
            {"network": _init_flax_params(head, keys[i], features), "scaling": _init_scaling()}
            for i in range(self.num_objectives)
        )
        return {"trunk": trunk, "heads": heads}

    def apply(
        self, params: Params, obs: jax.Array, objectives: Sequence[int] | None = None
    ) -> NetworkOutput:
        """obs [B, *observation_shape] -> NetworkOutput with one row per objective in `objectives`.

        `objectives` (static) selects which objective networks run, default all, in that order.
        """
        return self.apply_sets((params,), obs, objectives)[0]

    def apply_sets(
        self,
        param_sets: Sequence[Params],
        obs: jax.Array,
        objectives: Sequence[int] | None = None,
    ) -> tuple[NetworkOutput, ...]:
        """`apply` of several parameter sets (online and target) to one batch, one output each.

        The "fused" layout runs all of them in one pass (one first convolution for every
        network of every set); the other layouts apply each set in turn.
        """
        chex.assert_rank(obs, 1 + len(self.observation_shape))
        objectives = tuple(range(self.num_objectives)) if objectives is None else tuple(objectives)
        x = self.network_input(obs)
        if self.config.trunk == "separate" and self.layout == "fused":
            selected = [params[i] for params in param_sets for i in objectives]
            q, decision_value = fused_objective_networks(
                [p["network"] for p in selected], x, self.config.padding, self.conv
            )
            w = jnp.stack([p["scaling"]["w"] for p in selected])
            b = jnp.stack([p["scaling"]["b"] for p in selected])
            d = scaled_decision_value(decision_value, w[:, None], b[:, None])
            n = len(objectives)
            return tuple(
                NetworkOutput(
                    q=q[k * n : (k + 1) * n],
                    decision_value=decision_value[k * n : (k + 1) * n],
                    scaled_decision_value=d[k * n : (k + 1) * n],
                )
                for k in range(len(param_sets))
            )
        return tuple(self._apply(params, x, objectives) for params in param_sets)

    def _apply(self, params: Params, x: jax.Array, objectives: tuple[int, ...]) -> NetworkOutput:
        if self.config.trunk == "shared":
            features = self._torso().apply({"params": params["trunk"]}, x)
            head = self._head()
            outputs = [
                (
                    head.apply({"params": params["heads"][i]["network"]}, features),
                    params["heads"][i]["scaling"],
                )
                for i in objectives
            ]
            q = jnp.stack([out[0][0] for out in outputs])
            decision_value = jnp.stack([out[0][1] for out in outputs])
            w = jnp.stack([out[1]["w"] for out in outputs])
            b = jnp.stack([out[1]["b"] for out in outputs])
        else:
            module = self._objective_module()
            selected = [params[i] for i in objectives]
            if self.layout == "stacked":
                stacked = _stack(selected)
                q, decision_value = jax.vmap(lambda p: module.apply({"params": p}, x))(
                    stacked["network"]
                )
                w, b = stacked["scaling"]["w"], stacked["scaling"]["b"]
            else:
                outputs = [module.apply({"params": p["network"]}, x) for p in selected]
                q = jnp.stack([out[0] for out in outputs])
                decision_value = jnp.stack([out[1] for out in outputs])
                w = jnp.stack([p["scaling"]["w"] for p in selected])
                b = jnp.stack([p["scaling"]["b"] for p in selected])
        d = scaled_decision_value(decision_value, w[:, None], b[:, None])
        return NetworkOutput(q=q, decision_value=decision_value, scaled_decision_value=d)


def make_network(
    network_config: NetworkConfig, spec: EnvSpec, backend: str | None = None
) -> Network:
    """The objective networks of an environment (`spec`: observation shape and dtype, actions,
    objectives); "auto" layout and conv resolve per backend. Vector observations get the MLP
    torso, and the fused layout (which fuses first convolutions) falls back to unrolled."""
    backend = backend or jax.default_backend()
    layout = network_config.layout
    if layout == "auto":
        layout = _AUTO_LAYOUT.get(backend, "unrolled")
    if layout == "fused" and not spec.is_image:
        layout = "unrolled"
    conv = network_config.conv
    if conv == "auto":
        key = (backend, network_config.padding, network_config.border > 0)
        conv = _AUTO_CONV.get(key, "flax")
    return Network(
        network_config,
        spec.num_objectives,
        spec.num_actions,
        layout,
        conv,
        spec.observation_shape,
        spec.observation_dtype,
        spec.objectives,
    )


def feature_map_sizes(padding: str, border: int = 0, size: int = 50) -> tuple[int, ...]:
    """Spatial size after each convolution of a size x size view (Cleaner's 50 by default):
    SAME 13, 7, 7; VALID 11, 4, 2 (border 1: 12, 5, 3)."""
    size, sizes = size + 2 * border, []
    for _, kernel, stride in CONV_LAYERS:
        size = -(-size // stride) if padding == "SAME" else (size - kernel) // stride + 1
        sizes.append(size)
    return tuple(sizes)


def num_features(padding: str, border: int = 0) -> int:
    """Flattened torso output: SAME 3,136, VALID 256 (border 1: 576)."""
    return feature_map_sizes(padding, border)[-1] ** 2 * CONV_LAYERS[-1][0]


def layer_flops(
    network_config: NetworkConfig, num_actions: int = 3
) -> tuple[tuple[float, ...], float]:
    """Forward FLOPs (2 per multiply-add) per observation: each convolution's, and one
    dueling head's (two hidden layers, then the V, D and A outputs)."""
    padding, border = network_config.padding, network_config.border
    convs, channels = [], 1
    for (features, kernel, _), size in zip(
        CONV_LAYERS, feature_map_sizes(padding, border), strict=True
    ):
        convs.append(2.0 * size * size * kernel * kernel * channels * features)
        channels = features
    hidden = network_config.hidden
    head = 2 * 2.0 * num_features(padding, border) * hidden + 2.0 * hidden * (2 + num_actions)
    return tuple(convs), head


def count_flops(network_config: NetworkConfig, num_actions: int = 3) -> float:
    """Forward FLOPs (2 per multiply-add) per observation for one objective's network.

    About 9.1 MFLOP with SAME padding and 2.0 MFLOP with VALID (3.2 with a border of 1;
    hidden 128).
    """
    convs, head = layer_flops(network_config, num_actions)
    return sum(convs) + head


def count_update_flops(
    network_config: NetworkConfig,
    batch_size: int,
    num_objectives: int = 3,
    num_actions: int = 3,
) -> float:
    """FLOPs of the matrix products of one gradient update (`modqn.agent.learner.make_update`),
    from the layer shapes: per observation, the online networks' forward on s (F, every
    objective's network, or one shared torso and the heads) and its backward (2F: input and
    weight gradients of every layer, less the first convolution's input gradient, which
    nothing needs and XLA drops), then the online and target forwards on s' (2F). Padding
    taps count as computed. Optimiser and loss arithmetic are not counted."""
    convs, head = layer_flops(network_config, num_actions)
    torsos = num_objectives if network_config.trunk == "separate" else 1
    forward = torsos * sum(convs) + num_objectives * head
    backward = 2 * forward - torsos * convs[0]
    return batch_size * (forward + backward + 2 * forward)


def swap_modules(params: Params, replacements: dict[int, Params]) -> Params:
    """Replace objective modules: {objective index: that module's params tree from another run}.

    Only the separate trunk has independent modules; each replacement must have the same
    structure and shapes as the module it replaces (e.g. `other_params[i]`).
    """
    if not isinstance(params, tuple):
        raise ConfigError(
            "swap_modules: these params use a shared trunk, whose modules are not independent; "
            "swapping needs network.trunk='separate'"
        )
    modules = list(params)
    for index, module in replacements.items():
        if not 0 <= int(index) < len(modules):
            raise ConfigError(f"swap_modules: objective index {index} not in 0..{len(modules) - 1}")
        old, new = modules[index], module
        if jax.tree.structure(old) != jax.tree.structure(new):
            raise ConfigError(
                f"swap_modules: module {index} has a different structure than the one it replaces"
            )
        for a, b in zip(jax.tree.leaves(old), jax.tree.leaves(new), strict=True):
            if np.shape(a) != np.shape(b):
                raise ConfigError(
                    f"swap_modules: module {index} shapes differ ({np.shape(b)} vs {np.shape(a)});"
                    " both runs need the same network config and seed count"
                )
        modules[index] = new
    return tuple(modules)
