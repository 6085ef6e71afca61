"""The host loop: MODQN(-DV) on Gymnasium / MO-Gymnasium environments, in CleanRL's shape.

The environments are NumPy code, so they step in Python; acting, storing and learning are the
jitted loop's own pieces (`modqn.agent.loop.make_train` without an env: the same replay memory,
update, target schedule and exploration), jitted over the seeds. `host_trainer` gives the
runner the same `init(keys)` and `run_chunk(states, t0)` as the jitted loop, so run folders,
checkpoints, resume, metrics and progress are the same code.

Each seed steps its own `num_envs` copies, each reset when its episode ends (the transition
keeps the episode's true last observation). Environment state is not checkpointed: a resumed
run starts fresh episodes, seeded from the run's seed and the step it resumes at.
"""

from __future__ import annotations

import dataclasses

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.loop import StepMetrics, make_train
from modqn.config import Config
from modqn.envs import BoundEnv, EnvSpec, spec_from_gym
from modqn.envs.gym_make import make_gym_env, observation_wrapper
from modqn.tree import committed


def gym_spec(env_id: str, max_steps: int | None = None) -> EnvSpec:
    """The spec of a Gymnasium environment as `make_gym_env` makes it (its observation wrapper
    named)."""
    env = make_gym_env(env_id, max_steps)
    try:
        spec = spec_from_gym(env, env_id)
        return dataclasses.replace(spec, observation_wrapper=observation_wrapper(env))
    finally:
        env.close()


class HostEnvs:
    """`count` copies of one Gymnasium environment stepped in turn, each reset as its episode
    ends (a sync vector env whose step returns the true last observations)."""

    def __init__(self, env_id: str, count: int, spec: EnvSpec, max_steps: int | None = None):
        self.envs = [make_gym_env(env_id, max_steps) for _ in range(count)]
        self.spec = spec
        self._start = int(getattr(self.envs[0].action_space, "start", 0))

    def _obs(self, obs) -> np.ndarray:
        return np.asarray(obs, self.spec.observation_dtype).reshape(self.spec.observation_shape)

    def reset(self, seed: int) -> np.ndarray:
        return np.stack([self._obs(env.reset(seed=seed + i)[0]) for i, env in enumerate(self.envs)])

    def step(self, actions: np.ndarray):
        """(last observations, rewards [N, O], terminated, truncated, observations to act on)."""
        last, rewards, terminated, truncated, following = [], [], [], [], []
        for env, action in zip(self.envs, actions, strict=True):
            obs, reward, term, trunc, _ = env.step(int(action) + self._start)
            last.append(self._obs(obs))
            rewards.append(np.asarray(reward, np.float32).reshape(self.spec.num_objectives))
            terminated.append(bool(term))
            truncated.append(bool(trunc))
            following.append(self._obs(env.reset()[0]) if term or trunc else last[-1])
        return (
            np.stack(last),
            np.stack(rewards),
            np.array(terminated),
            np.array(truncated),
            np.stack(following),
        )

    def close(self) -> None:
        for env in self.envs:
            env.close()


class HostTrainer:
    """`init(keys)` and `run_chunk(states, t0)` over a leading seed axis, as the runner's
    jitted trainer gives them, with the environments stepped on the host."""

    def __init__(self, config: Config, spec: EnvSpec):
        self.config, self.spec = config, spec
        tc = config.train
        self.trainer = make_train(config, BoundEnv(None, None, spec))
        self.num_envs = tc.num_envs
        self.iterations = tc.chunk_steps // tc.num_envs
        self.envs: list[HostEnvs] | None = None
        self._init = jax.jit(jax.vmap(self.trainer.init, in_axes=(0, None, None)))
        # One program per step: store, learn, and act on the next observations. The state is
        # donated, so that the replay memory is written in place rather than copied each step.
        self._first_act = jax.jit(jax.vmap(self._first_act_one, in_axes=(0, None)))
        self._step = jax.jit(
            jax.vmap(self._step_one, in_axes=(0, 0, 0, 0, 0, 0, 0, 0, None)), donate_argnums=0
        )

    def init(self, keys: jax.Array, use_decision_values, priorities):
        data = keys if keys.dtype == jnp.uint32 else jax.random.key_data(keys)
        self._seeds = [int(k) for k in np.asarray(data).reshape(len(keys), -1)[:, -1]]
        return self._init(keys, use_decision_values, priorities)

    def _first_act_one(self, state, t):
        """The actions on a chunk's first observations (from a key of their own)."""
        return self.trainer.act(state, jax.random.fold_in(state.key, t), t)

    def _step_one(self, state, actions, d, last_obs, reward, terminated, truncated, obs, t):
        """The algorithm box after the environments stepped from global step t: store, learn,
        update the target; then the actions for step t + num_envs."""
        state, metrics, _ = self.trainer.record(
            state, actions, d, reward, terminated, truncated, last_obs
        )
        key, learn_key, act_key = jax.random.split(state.key, 3)
        state = self.trainer.learn_and_update_target(state.replace(key=key, obs=obs), learn_key, t)
        next_actions, next_d = self.trainer.act(state, act_key, t + self.num_envs)
        return state, metrics, next_actions, next_d

    def _start_episodes(self, states, t0: int):
        """Fresh environments and episodes (a new run, or a resumed one: episodes in flight
        were not saved), seeded from each seed's key and the step."""
        if self.envs is None:
            self.envs = [
                HostEnvs(self.spec.id, self.num_envs, self.spec, self.config.env.max_steps)
                for _ in self._seeds
            ]
        obs = np.stack(
            [
                envs.reset(seed=(s * 1_000_003 + t0) % 2**31)
                for envs, s in zip(self.envs, self._seeds, strict=True)
            ]
        )
        zeros = jax.tree.map(jnp.zeros_like, (states.episode_return, states.episode_length))
        # Committed as the rest of the state is: else the chunk's first step, fed these fresh
        # arrays, and its later steps, fed the step's own outputs, compile apart.
        return committed(
            states.replace(
                obs=jnp.asarray(obs),
                episode_return=zeros[0],
                episode_length=zeros[1],
                episode_d_sum=jnp.zeros_like(states.episode_d_sum),
            )
        )

    def run_chunk(self, states, t0):
        t0 = int(t0)
        if self.envs is None or t0 != getattr(self, "_next_t0", None):
            states = self._start_episodes(states, t0)
        chunk = []
        actions, d = self._first_act(states, jnp.int32(t0))
        for i in range(self.iterations):
            t = jnp.int32(t0 + i * self.num_envs)
            steps = [envs.step(a) for envs, a in zip(self.envs, np.asarray(actions), strict=True)]
            last, reward, terminated, truncated, following = (
                np.stack(column) for column in zip(*steps, strict=True)
            )
            states, metrics, actions, d = self._step(
                states, actions, d, last, reward, terminated, truncated, following, t
            )
            chunk.append(metrics)
        self._next_t0 = t0 + self.iterations * self.num_envs
        stacked = jax.tree.map(lambda *xs: jnp.stack(xs, axis=1), *chunk)  # [S, T, N]
        return states, StepMetrics(*stacked)

    def close(self) -> None:
        for envs in self.envs or ():
            envs.close()


def host_trainer(config: Config):
    """The runner's (init, run_chunk) pair for a Gymnasium environment id."""
    trainer = HostTrainer(config, gym_spec(config.env.id, config.env.max_steps))
    use_dv = jnp.asarray(config.train.decision_values)
    priorities = jnp.asarray(config.train.priorities_for(trainer.spec.objectives), jnp.float32)
    return (lambda keys: trainer.init(keys, use_dv, priorities)), trainer.run_chunk
