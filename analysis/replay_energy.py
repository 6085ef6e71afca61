"""How much of the experience that fills the replay memory is at low energy, or charging, under
the uniformly random policy that fills it during warm-up: Cleaner's dynamics alone (no
rendering), many environments at once, episodes restarted as training restarts them.

python analysis/replay_energy.py [--spread 0.9] [--envs 256] [--steps 4000]

A step "at low energy" earns rg = -1 (E <= 0.1); a step "charging" earns rg > 0 (on a charger,
E < 1). The last column counts the steps that are both: the transitions from which the
recharging module learns what a charger is worth when it matters.
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp

from modqn.envs.cleaner import EnvParams, reset_state
from modqn.envs.cleaner.dynamics import transition


def fractions(params: EnvParams, envs: int, steps: int, seed: int = 0) -> dict[str, float]:
    def step(carry, key):
        state = carry
        k_action, k_step, k_reset = jax.random.split(key, 3)
        action = jax.random.randint(k_action, (), 0, 3)
        state, facts = transition(k_step, state, action, params)
        done = facts.terminated | facts.truncated
        fresh = reset_state(k_reset, params)
        state = jax.tree.map(lambda new, old: jnp.where(done, new, old), fresh, state)
        rg = facts.reward[2]
        return state, jnp.stack([rg <= -1.0, rg > 0, (rg > 0) & (state.energy <= 0.2)])

    def run(key):
        k0, k1 = jax.random.split(key)
        _, counts = jax.lax.scan(step, reset_state(k0, params), jax.random.split(k1, steps))
        return counts.mean(axis=0)

    keys = jax.random.split(jax.random.key(seed), envs)
    low, charging, charging_low = jax.jit(jax.vmap(run))(keys).mean(axis=0).tolist()
    return {"low energy": low, "charging": charging, "charging at E <= 0.2": charging_low}


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--spread", type=float, nargs="+", default=[0.0, 0.9])
    parser.add_argument("--envs", type=int, default=256)
    parser.add_argument("--steps", type=int, default=4000)
    args = parser.parse_args()
    print(f"random policy, {args.envs} envs x {args.steps} steps; fraction of steps:")
    for spread in args.spread:
        figures = fractions(EnvParams(energy_start_spread=spread), args.envs, args.steps)
        print(f"  spread {spread:.2f}: " + ", ".join(f"{k} {v:.4f}" for k, v in figures.items()))


if __name__ == "__main__":
    main()
