"""What each trained module expects as the battery drains: its state value by energy level,
and how a charger in view, or under the agent, changes the recharging module's value.

python analysis/module_values.py RUN_DIR [RUN_DIR ...] [--states 2048] [--which best]

Counterfactual views: the same states (fresh layouts, the agent at its start point) rendered
at each energy level, with the chargers drawn and with them removed. A module's state value
is the dueling network's V = mean over actions of Q (its advantages have mean 0), averaged
over the states as drawn, as is its scaled decision value d. "in view"
states have a charger covering more than 30 pixels of the view without touching it; "on
charger" states touch one (the charging rule's contact distance).
"""

from __future__ import annotations

import argparse

import jax
import jax.numpy as jnp
import numpy as np

from modqn.agent.networks import make_network
from modqn.envs.cleaner.cleaner import Cleaner
from modqn.envs.cleaner.constants import OBJECTIVE_SHORT
from modqn.envs.cleaner.dynamics import touching
from modqn.envs.cleaner.observation import render_observation
from modqn.host.checkpoint import load_run

ENERGIES = (1.0, 0.6, 0.3, 0.2, 0.12, 0.06)
MIN_CHARGER_PIXELS = 30


def _mean(values: np.ndarray) -> str:
    return f"{values.mean():+7.2f}" if values.size else "    n/a"


def views(states, energy: float, chargers: bool) -> jax.Array:
    states = states.replace(energy=jnp.full_like(states.energy, energy))
    if not chargers:
        states = states.replace(charger_mask=jnp.zeros_like(states.charger_mask))
    return jax.vmap(render_observation)(states)


def main() -> None:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("runs", nargs="+")
    parser.add_argument("--states", type=int, default=2048)
    parser.add_argument("--seed", type=int, default=7)
    parser.add_argument("--which", choices=("best", "last"), default="best")
    args = parser.parse_args()

    env = Cleaner()
    keys = jax.random.split(jax.random.key(args.seed), args.states)
    _, states = jax.vmap(lambda k: env.reset(k, env.default_params))(keys)
    on_charger = np.asarray(
        jax.vmap(lambda s: touching(s.agent_pos, s.chargers, s.charger_mask))(states)
    )
    # Rendered once, for every run and seed: {(energy, chargers drawn): [B, 50, 50, 1]}.
    observations = {
        (energy, drawn): views(states, energy, drawn)
        for energy in ENERGIES
        for drawn in (True, False)
    }
    full = ENERGIES[0]
    charger_pixels = np.asarray(
        (observations[full, True] != observations[full, False]).sum(axis=(1, 2, 3))
    )
    in_view = (charger_pixels > MIN_CHARGER_PIXELS) & ~on_charger
    print(
        f"{args.states} states: {in_view.sum()} with a charger in view, {on_charger.sum()} on one"
    )

    rg = OBJECTIVE_SHORT.index("rg")
    for run_dir in args.runs:
        run = load_run(run_dir, which=args.which)
        net = jax.jit(make_network(run.config.network, run.spec).apply)
        for seed_index, seed in enumerate(run.seeds):
            params = jax.tree.map(lambda x, i=seed_index: x[i], run.params)
            print(f"\n{run_dir}, seed {seed} ({args.which} checkpoint)")
            names = " ".join(f"{'V_' + o:>7}" for o in OBJECTIVE_SHORT)
            scaled = " ".join(f"{'d_' + o:>5}" for o in OBJECTIVE_SHORT)
            print(f"{'energy':>6} {names} {scaled}   V_rg: charger in view - removed, on - removed")
            for energy in ENERGIES:
                with_chargers = net(params, observations[energy, True])
                without = net(params, observations[energy, False])
                value = np.asarray(with_chargers.q.mean(axis=-1))  # [O, B]
                d = np.asarray(with_chargers.scaled_decision_value)
                gain = value[rg] - np.asarray(without.q.mean(axis=-1))[rg]
                print(
                    f"{energy:6.2f} "
                    + " ".join(f"{v:7.2f}" for v in value.mean(axis=1))
                    + " "
                    + " ".join(f"{x:5.2f}" for x in d.mean(axis=1))
                    + f"   {_mean(gain[in_view])} {_mean(gain[on_charger])}"
                )


if __name__ == "__main__":
    main()
