"""A trained MODQN(-DV) agent as a weight-conditioned policy, for MORL tooling.

`MODQNPolicy.eval(obs, w)` returns the greedy action under priorities `w` (the paper's
q_sigma, section "Decision Value"), the call MORL libraries make on a preference-conditioned
agent (MORL-Baselines' `eval_mo` and `policy_evaluation_mo` also read `gamma`); it drives
the Gymnasium env its run was trained on directly, in the layout that env produces.
"""

from __future__ import annotations

import functools
from typing import Any

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.networks import make_network
from modqn.config import ConfigError, NetworkConfig, check_priorities
from modqn.envs import EnvSpec
from modqn.evaluation.rollouts import greedy_actions


@functools.partial(jax.jit, static_argnames=("net",))
def _act(net, params, obs, weights, keys, use_dv, mu_scale):
    return greedy_actions(
        net, params, obs, weights, keys, use_dv, mu_scale, tuple(range(net.num_objectives))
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

    `run_or_params`: a loaded run (`modqn.host.checkpoint.load_run`), whose network config,
    environment spec, discount and variant are used, or canonical params (with or without the
    leading seed axis) plus `network_config` and `spec`. `use_decision_values` None: the run's
    variant (True for bare params). Ties are broken by mu, drawn from an internal key seeded
    by `seed`. `gamma` is the discount the modules learned with; `last_decision_values` the
    scaled d_i [B, O] of the last `act`.
    """

    def __init__(
        self,
        run_or_params: Any,
        network_config: NetworkConfig | None = None,
        use_decision_values: bool | None = None,
        seed_index: int = 0,
        mu_scale: float | None = None,
        seed: int = 0,
        spec: EnvSpec | None = None,
    ):
        if hasattr(run_or_params, "config") and hasattr(run_or_params, "params"):
            config = run_or_params.config
            network_config = network_config or config.network
            default_dv, default_mu = config.train.decision_values, config.train.mu_scale
            params = run_or_params.params
            spec = spec or run_or_params.spec
            self.gamma = float(config.train.discount)
        else:
            if network_config is None or spec is None:
                raise ConfigError("MODQNPolicy: bare params need a network_config and a spec")
            default_dv, default_mu, params = True, 0.01, run_or_params
            self.gamma = 0.99
        self.network_config = network_config
        self.spec = spec
        self.net = make_network(network_config, spec)
        self.params = _single_model(params, self.net, seed_index)
        self.use_decision_values = (
            default_dv if use_decision_values is None else bool(use_decision_values)
        )
        self.mu_scale = default_mu if mu_scale is None else float(mu_scale)
        self._key = jax.random.key(seed)
        self.last_decision_values: np.ndarray | None = None

    def act(self, obs, w, keys: jax.Array | None = None) -> np.ndarray:
        """Greedy actions [B] for observations [B, *observation_shape] in the environment's
        layout and weights [O] or [B, O]; `keys` [B] draw the tie-breaking mu (default: from
        the policy's own key)."""
        spec = self.spec
        obs = np.asarray(obs)
        shape = tuple(spec.observation_shape)
        if (
            obs.ndim == len(shape) + 1
            and obs.shape[1:] != shape
            and obs.size == obs.shape[0] * (np.prod(shape))
            and len(shape) == 1
        ):
            obs = obs.reshape(obs.shape[0], *shape)  # a vector env's (B, ...) observations
        if obs.ndim != len(shape) + 1 or obs.shape[1:] != shape:
            raise ValueError(
                f"obs: {spec.id} observations are {list(shape)}: expected [B, "
                f"{', '.join(map(str, shape))}], got {list(obs.shape)}"
            )
        if (
            spec.observation_dtype == "uint8"
            and obs.dtype != np.uint8
            and not (np.issubdtype(obs.dtype, np.integer) and ((obs >= 0) & (obs <= 255)).all())
        ):  # a float image in [0, 1] would be cast to an almost black one
            raise ValueError(
                f"obs: expected {spec.id}'s uint8 images (0 to 255), got {obs.dtype} values"
            )
        count = spec.num_objectives
        w = np.asarray(w, dtype=np.float64)
        rows = w[None] if w.ndim == 1 else w
        if rows.ndim != 2 or rows.shape[0] not in (1, obs.shape[0]):
            raise ValueError(
                f"w: expected [{count}] or [B, {count}] ({', '.join(spec.objectives)}), "
                f"got {w.shape}"
            )
        rows = np.array([check_priorities(r, "w", spec.objectives) for r in rows])
        rows = np.broadcast_to(rows, (obs.shape[0], count))
        if keys is None:
            self._key, subkey = jax.random.split(self._key)
            keys = jax.random.split(subkey, obs.shape[0])
        elif jnp.shape(keys) != (obs.shape[0],):
            raise ValueError(f"keys: expected [{obs.shape[0]}] keys, got {jnp.shape(keys)}")
        actions, d = _act(
            self.net,
            self.params,
            jnp.asarray(obs, spec.observation_dtype),
            jnp.asarray(rows, jnp.float32),
            keys,
            jnp.asarray(self.use_decision_values),
            jnp.float32(self.mu_scale),
        )
        self.last_decision_values = np.asarray(d)
        return np.asarray(actions)

    def eval(self, obs, w) -> int:
        """Greedy action for one observation under weight vector w [O]."""
        return int(self.act(np.asarray(obs)[None], w)[0])

    __call__ = eval
