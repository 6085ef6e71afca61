"""A trained MODQN(-DV) agent as a weight-conditioned policy, for MORL tooling.

`MODQNPolicy.eval(obs, w)` returns the greedy action under priorities `w` (the paper's
q_sigma, section "Decision Value"), the call MORL libraries make on a preference-conditioned
agent; it drives the Gymnasium env `gymnasium.make("cleaner-v0")` directly.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from modqn.config import ConfigError, NetworkConfig, check_priorities
from modqn.env.constants import NUM_OBJECTIVES, OBS_SIZE
from modqn.evaluation import greedy_actions
from modqn.networks import make_network


@functools.partial(jax.jit, static_argnames=("net",))
def _act(net, params, obs, weights, keys, use_dv, mu_scale):
    return greedy_actions(
        net, params, obs, weights, keys, use_dv, mu_scale, tuple(range(NUM_OBJECTIVES))
    )


def _single_model(params: Any, net, seed_index: int) -> Any:
    """Canonical params of one model: index the seed axis when the tree has one."""
    expected = jax.eval_shape(net.init, jax.random.key(0))
    leaf, shape = jax.tree.leaves(params)[0], jax.tree.leaves(expected)[0].shape
    if np.shape(leaf) == shape:
        return params
    if np.shape(leaf)[1:] != shape:
        raise ConfigError(
            f"MODQNPolicy: params do not match the network config (leaf {np.shape(leaf)}, "
            f"expected {shape} or [S, *{shape}])"
        )
    seeds = np.shape(leaf)[0]
    if not 0 <= seed_index < seeds:
        raise ConfigError(f"seed_index: {seed_index} not in 0..{seeds - 1}")
    return jax.tree.map(lambda x: x[seed_index], params)


class MODQNPolicy:
    """Greedy MODQN(-DV) agent conditioned on a priority (weight) vector.

    `run_or_params`: a loaded run (`modqn.checkpoint.load_run`), whose network config and
    variant are used, or canonical params (with or without the leading seed axis) plus
    `network_config`. `use_decision_values` None: the run's variant (True for bare params).
    Ties are broken by mu, drawn from an internal key seeded by `seed`.
    """

    def __init__(
        self,
        run_or_params: Any,
        network_config: NetworkConfig | None = None,
        use_decision_values: bool | None = None,
        seed_index: int = 0,
        mu_scale: float | None = None,
        seed: int = 0,
    ):
        if hasattr(run_or_params, "config") and hasattr(run_or_params, "params"):
            config = run_or_params.config
            network_config = network_config or config.network
            default_dv, default_mu = config.train.decision_values, config.train.mu_scale
            params = run_or_params.params
        else:
            if network_config is None:
                raise ConfigError("MODQNPolicy: bare params need a network_config")
            default_dv, default_mu, params = True, 0.01, run_or_params
        self.network_config = network_config
        self.net = make_network(network_config)
        self.params = _single_model(params, self.net, seed_index)
        self.use_decision_values = (
            default_dv if use_decision_values is None else bool(use_decision_values)
        )
        self.mu_scale = default_mu if mu_scale is None else float(mu_scale)
        self._key = jax.random.key(seed)
        self.last_decision_values: np.ndarray | None = None

    def act(self, obs, w, keys: jax.Array | None = None) -> np.ndarray:
        """Greedy actions [B] for observations [B, 50, 50, 1] uint8 and weights [O] or [B, O];
        `keys` [B] draw the tie-breaking mu (default: from the policy's own key)."""
        obs = np.asarray(obs)
        if obs.ndim != 4 or obs.shape[1:] != (OBS_SIZE, OBS_SIZE, 1):
            raise ValueError(f"obs: expected [B, {OBS_SIZE}, {OBS_SIZE}, 1], got {obs.shape}")
        if obs.dtype != np.uint8 and not (
            np.issubdtype(obs.dtype, np.integer) and ((obs >= 0) & (obs <= 255)).all()
        ):  # a float image in [0, 1] would be cast to an almost black one
            raise ValueError(
                f"obs: expected Cleaner's uint8 images (0 to 255), got {obs.dtype} values"
            )
        w = np.asarray(w, dtype=np.float64)
        rows = w[None] if w.ndim == 1 else w
        if rows.ndim != 2 or rows.shape[0] not in (1, obs.shape[0]):
            raise ValueError(
                f"w: expected [{NUM_OBJECTIVES}] or [B, {NUM_OBJECTIVES}], got {w.shape}"
            )
        rows = np.array([check_priorities(r, "w") for r in rows])
        rows = np.broadcast_to(rows, (obs.shape[0], NUM_OBJECTIVES))
        if keys is None:
            self._key, subkey = jax.random.split(self._key)
            keys = jax.random.split(subkey, obs.shape[0])
        elif jnp.shape(keys) != (obs.shape[0],):
            raise ValueError(f"keys: expected [{obs.shape[0]}] keys, got {jnp.shape(keys)}")
        actions, d = _act(
            self.net,
            self.params,
            jnp.asarray(obs, jnp.uint8),
            jnp.asarray(rows, jnp.float32),
            keys,
            jnp.asarray(self.use_decision_values),
            jnp.float32(self.mu_scale),
        )
        self.last_decision_values = np.asarray(d)
        return np.asarray(actions)

    def eval(self, obs, w) -> int:
        """Greedy action for one observation [50, 50, 1] under weight vector w [O]."""
        return int(self.act(np.asarray(obs)[None], w)[0])

    __call__ = eval
