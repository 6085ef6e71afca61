"""Cleaner's recharging problem at Cleaner's time scale, in the toy `Battery` corridor: the
diagnosis of docs/results.md ("Each module alone") trains on these as
`--env.id battery_envs:FACTORY` with `PYTHONPATH=analysis`.

A battery of 1,000 steps whose penalty starts at 100 left, as Cleaner's starts 900 steps after a
full battery; episodes of 2,000 steps, as Cleaner's. The charger is 20 cells from the start, in
a corridor of 40, so that a random walk often runs out of energy before it gets there (its
expected time to the charger is about 1,200 steps), as Cleaner's random policy often does.
"""

from modqn.envs.toy import Battery, ToyParams


def long_battery(env_config=None):
    """`env.energy_start_spread` gives its exploring starts, as Cleaner's."""
    spread = getattr(env_config, "energy_start_spread", 0.0)
    env = Battery(length=40, capacity=1000, low=100, start_spread=spread)
    return env, ToyParams(max_steps=2000)
