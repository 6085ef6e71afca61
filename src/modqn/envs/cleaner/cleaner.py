"""The Cleaner environment, gymnax-style: layout, dynamics and camera wired together."""

from __future__ import annotations

from typing import Any

import jax

from modqn.envs.cleaner.constants import (
    NUM_ACTIONS,
    NUM_DIRT,
    NUM_OBJECTIVES,
    OBJECTIVE_NAMES,
    OBJECTIVE_SHORT,
    OBS_SIZE,
)
from modqn.envs.cleaner.dynamics import transition
from modqn.envs.cleaner.layout import reset_layout, reset_state
from modqn.envs.cleaner.observation import render_observation
from modqn.envs.cleaner.types import EnvParams, EnvState
from modqn.envs.protocol import EnvSpec
from modqn.tree import skip_unless, update_rows


class Cleaner:
    """Cleaner (docs/cleaner.md; paper section "Cleaner") as a pure, jittable JAX env.

    A disc-shaped robot on a 15 x 15 floor with random obstacles and chargers collects dirt
    while keeping its battery up. `reset(key, params) -> (obs, state)` and
    `step(key, state, action, params) -> (obs, state, reward, terminated, truncated, info)`,
    obs uint8 [50, 50, 1], reward float32 [3] as (ca, fc, rg), terminated and truncated bool
    scalars. Both jit and vmap. `step` does not reset; `step_auto_reset` does.

    Choices where docs/cleaner.md leaves one: contacts (collision penalty, charging, dirt pickup)
    are evaluated at the pose after the move, not one step late as in the reference; the
    charger count defaults to the reference's 1..2 (EnvParams.max_chargers); the heading is
    wrapped to (-pi, pi].
    """

    num_actions: int = NUM_ACTIONS
    num_objectives: int = NUM_OBJECTIVES
    observation_shape: tuple[int, int, int] = (OBS_SIZE, OBS_SIZE, 1)

    @property
    def default_params(self) -> EnvParams:
        """The rules of docs/cleaner.md (reference values where the paper text differs)."""
        return EnvParams()

    def spec(self, params: EnvParams) -> EnvSpec:
        """The protocol's spec (`modqn.envs.protocol`). One step's reward (ca, fc, rg): ca in
        {-1, 0}; fc the dirt items touched in the step (at most all NUM_DIRT); rg -1 at low
        energy, else the energy charged, at most `charge_rate` (of a missing 1)."""
        return EnvSpec(
            id="cleaner-v0",
            observation_shape=self.observation_shape,
            observation_dtype="uint8",
            num_actions=NUM_ACTIONS,
            objectives=OBJECTIVE_SHORT,
            objective_names=OBJECTIVE_NAMES,
            reward_low=(-1.0, 0.0, -1.0),
            reward_high=(0.0, float(NUM_DIRT), float(params.charge_rate)),
            max_episode_steps=int(params.max_steps),
        )

    def reset(self, key: jax.Array, params: EnvParams) -> tuple[jax.Array, EnvState]:
        """A new random layout and its first observation: (obs [50, 50, 1] uint8, state)."""
        state = reset_state(key, params)
        return render_observation(state), state

    def step(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """One transition, without reset: (obs, state, reward [3], terminated, truncated, info).

        info["collected"] [20] bool: the dirt items collected (and respawned) this step.
        """
        next_state, facts = transition(key, state, action, params)
        info = {"collected": facts.collected}
        return (
            render_observation(next_state),
            next_state,
            facts.reward,
            facts.terminated,
            facts.truncated,
            info,
        )

    def step_auto_reset(
        self, key: jax.Array, state: EnvState, action: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """`step`, then a fresh episode where this one ended (terminated or truncated).

        reward, terminated and truncated are the transition's; when the episode ended, the
        returned state and obs are those of a new reset, and info carries the pre-reset facts:
        info["final_state"] (the terminal state), info["done"]. The new layout is drawn only
        when the episode ended (`skip_unless`: a branch here, and under vmap only on steps
        where some environment's episode ended), and the observation is rendered once, from
        the selected state.
        """
        key_step, key_reset = jax.random.split(key)
        next_state, facts = transition(key_step, state, action, params)
        done = facts.terminated | facts.truncated
        selected = skip_unless(done, _fresh_episode, next_state, key_reset, params, done)
        info = {"collected": facts.collected, "done": done, "final_state": next_state}
        return (
            render_observation(selected),
            selected,
            facts.reward,
            facts.terminated,
            facts.truncated,
            info,
        )

    def step_batch_auto_reset(
        self, keys: jax.Array, states: EnvState, actions: jax.Array, params: EnvParams
    ) -> tuple[jax.Array, EnvState, jax.Array, jax.Array, jax.Array, dict[str, Any]]:
        """`vmap(step_auto_reset)` for a batch [B] of environments, computing resets only for
        the environments whose episode ended: the same numbers, at a fraction of the cost.

        Call it on the batch (do not vmap it). Ended environments are reset up to
        `reset_slots(B)` at a time inside a `lax.while_loop` that runs only while some are
        pending, so a step with no episode end does no reset work at all. Each environment
        draws its reset from the same key as in `step_auto_reset`, so results are identical.
        """
        batch = keys.shape[0]
        split = jax.vmap(jax.random.split)(keys)
        next_states, facts = jax.vmap(transition, in_axes=(0, 0, 0, None))(
            split[:, 0], states, actions, params
        )
        done = facts.terminated | facts.truncated

        def fresh(index, take):
            return jax.vmap(reset_layout, in_axes=(0, None, 0))(split[index, 1], params, take)

        selected = update_rows(done, fresh, next_states, reset_slots(batch))
        info = {"collected": facts.collected, "done": done, "final_state": next_states}
        return (
            jax.vmap(render_observation)(selected),
            selected,
            facts.reward,
            facts.terminated,
            facts.truncated,
            info,
        )


def _fresh_episode(
    _ended: EnvState, key: jax.Array, params: EnvParams, needed: jax.Array
) -> EnvState:
    """A new episode's state in place of an ended one (`skip_unless`'s update; under vmap it
    runs for the whole batch, and `needed` spares the environments that did not end the
    free-point sampler's fallback loop)."""
    return reset_layout(key, params, needed)


def reset_slots(batch: int) -> int:
    """Resets computed per pass of `step_batch_auto_reset`: about one per 256 environments
    (episodes last hundreds of steps, so more than that rarely end in the same step)."""
    return max(1, min(batch, -(-batch // 256)))


CLEANER_SPEC = Cleaner().spec(EnvParams())
"""Cleaner's spec under the default rules (docs/cleaner.md)."""
