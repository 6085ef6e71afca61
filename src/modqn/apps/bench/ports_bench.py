"""The JAX ports' speed beside MO-Gymnasium's envs (`modqn.envs.ports`): batched env steps
against one MO-Gymnasium env, and MODQN-DV's whole loop jitted on the port against the host
loop on the MO-Gymnasium env, measured in one sitting."""

from __future__ import annotations

import dataclasses
import time
from collections.abc import Sequence

import jax
import jax.numpy as jnp
import numpy as np

from modqn.config import Config, EnvConfig
from modqn.envs import registry
from modqn.envs.ports import PORTS, Port

BATCH_SIZES = (1, 1024)


def ports_named(gym_ids: Sequence[str] = ()) -> tuple[Port, ...]:
    """The ports of `gym_ids` (MO-Gymnasium ids; all when empty); a ValueError names an id
    without one."""
    if not gym_ids:
        return PORTS
    known = {p.gym_id: p for p in PORTS}
    unknown = [i for i in gym_ids if i not in known]
    if unknown:
        raise ValueError(f"no JAX port of {unknown}; the ports: {', '.join(known)}")
    return tuple(known[i] for i in gym_ids)


def make_batched_rollout(bound: registry.BoundEnv, num_envs: int, steps: int):
    """A jitted `rollout(key) -> (checksum, episodes ended)`: `steps` steps of `num_envs`
    copies, random actions, each copy reset where it ended (every observation summed into
    the checksum, so that none is optimised away)."""
    env, params, spec = bound

    def rollout(key: jax.Array):
        key, reset_key = jax.random.split(key)
        _, state = jax.vmap(env.reset, in_axes=(0, None))(
            jax.random.split(reset_key, num_envs), params
        )

        def body(carry, _):
            key, state, checksum, ended = carry
            key, action_key, step_key, reset_key = jax.random.split(key, 4)
            actions = jax.random.randint(action_key, (num_envs,), 0, spec.num_actions)
            obs, stepped, _, terminated, truncated, _ = jax.vmap(env.step, in_axes=(0, 0, 0, None))(
                jax.random.split(step_key, num_envs), state, actions, params
            )
            done = terminated | truncated
            _, fresh = jax.vmap(env.reset, in_axes=(0, None))(
                jax.random.split(reset_key, num_envs), params
            )
            state = jax.tree.map(
                lambda a, b: jnp.where(done.reshape(done.shape + (1,) * (a.ndim - 1)), a, b),
                fresh,
                stepped,
            )
            checksum = checksum + jnp.sum(obs.astype(jnp.float32))
            return (key, state, checksum, ended + jnp.sum(done, dtype=jnp.int32)), None

        init = (key, state, jnp.float32(0), jnp.int32(0))
        (_, _, checksum, ended), _ = jax.lax.scan(body, init, None, length=steps)
        return checksum, ended

    return jax.jit(rollout)


def bench_batched(port: Port, num_envs: int, steps: int = 200, repeats: int = 3) -> dict:
    """Best-of-`repeats` env steps per second of the port's batched rollout (compile excluded)."""
    bound = registry.make(EnvConfig(id=port.jax_id))
    rollout = make_batched_rollout(bound, num_envs, steps)
    key = jax.random.key(0)
    jax.block_until_ready(rollout(key))
    times = []
    for i in range(repeats):
        start = time.perf_counter()
        jax.block_until_ready(rollout(jax.random.fold_in(key, i + 1)))
        times.append(time.perf_counter() - start)
    return {"num_envs": num_envs, "steps_per_s": num_envs * steps / min(times)}


def bench_mo_gymnasium(port: Port, steps: int = 3000, repeats: int = 3) -> dict:
    """Best-of-`repeats` steps per second of `mo_gymnasium.make(port.gym_id)` stepped from
    Python with random actions, reset at each episode's end."""
    import mo_gymnasium

    env = mo_gymnasium.make(port.gym_id)
    env.reset(seed=0)
    rng = np.random.default_rng(0)
    rates = []
    for _ in range(repeats):
        actions = rng.integers(0, env.action_space.n, steps)
        start = time.perf_counter()
        for a in actions:
            _, _, terminated, truncated, _ = env.step(int(a))
            if terminated or truncated:
                env.reset()
        rates.append(steps / (time.perf_counter() - start))
    env.close()
    return {"steps_per_s": max(rates), "all_steps_per_s": rates}


def loop_config(env_id: str, steps: int, rounds: int = 3) -> Config:
    """MODQN-DV at the quick preset's learner (its MLP torso on vector observations) on
    `env_id`, in chunks of `steps`, learning from the first step on: the loop both sides time."""
    base = Config.quick(env_id)
    train = dataclasses.replace(
        base.train,
        learning_starts=0,
        chunk_steps=steps,
        total_steps=(rounds + 1) * steps,
        replay_size=steps,
        decision_values=True,
    )
    return base.replace(env=dataclasses.replace(base.env, id=env_id), train=train)


def host_loop_timer(port: Port, steps: int, rounds: int = 3):
    """One seed's host loop on the MO-Gymnasium env, compiled and its memory filled by a first
    chunk; returns a function that times the next chunk in env steps per second."""
    from modqn.agent.loop import seed_keys
    from modqn.host.gym_loop import host_trainer

    init, run_chunk = host_trainer(loop_config(port.gym_id, steps, rounds))
    state = init(seed_keys(0, 1))
    state, _ = run_chunk(state, 0)
    jax.block_until_ready(state)
    t = steps

    def timed() -> float:
        nonlocal state, t
        start = time.perf_counter()
        state, _ = run_chunk(state, t)
        jax.block_until_ready(state)
        t += steps
        return steps / (time.perf_counter() - start)

    return timed


def loop_rates(port: Port, steps: int = 1000, rounds: int = 3) -> dict:
    """MODQN-DV's whole loop, one seed: jitted on the port (`train_bench.loop_timer`) and the
    host loop on MO-Gymnasium's env, both compiled first, then timed a chunk of `steps` each
    in turn for `rounds` rounds (the machine's load hits both alike); the best of each."""
    from modqn.apps.bench.train_bench import loop_timer

    jitted = loop_timer(loop_config(port.jax_id, steps, rounds), steps)
    host = host_loop_timer(port, steps, rounds)
    rates: dict[str, list[float]] = {"jitted": [], "host": []}
    for _ in range(rounds):
        rates["jitted"].append(jitted())
        rates["host"].append(host())
    best = {k: max(v) for k, v in rates.items()}
    return {
        "jitted_loop_steps_per_s": best["jitted"],
        "host_loop_steps_per_s": best["host"],
        "loop_ratio": best["jitted"] / best["host"],
        "all_jitted_steps_per_s": rates["jitted"],
        "all_host_steps_per_s": rates["host"],
    }


def run_ports_bench(
    gym_ids: Sequence[str] = (),
    loops: bool = True,
    batch_sizes: Sequence[int] = BATCH_SIZES,
    loop_steps: int = 1000,
    say=print,
) -> list[dict]:
    """Per port (of `gym_ids`, default all): batched steps/s at each of `batch_sizes` and
    MO-Gymnasium's single env, and with `loops` the two whole loops and their ratio
    (`loop_rates`)."""
    rows = []
    for port in ports_named(gym_ids):
        batched = [bench_batched(port, n) for n in batch_sizes]
        gym = bench_mo_gymnasium(port)
        row = {
            "port": port.jax_id,
            "mo_gymnasium": port.gym_id,
            "batched": batched,
            "mo_gymnasium_steps_per_s": gym["steps_per_s"],
        }
        rates = " / ".join(f"{r['steps_per_s']:,.0f}" for r in batched)
        sizes = " / ".join(str(r["num_envs"]) for r in batched)
        say(
            f"{port.jax_id}: batched ({sizes} envs) {rates} steps/s; {port.gym_id} "
            f"{gym['steps_per_s']:,.0f} steps/s"
        )
        if loops:
            row.update(loop_rates(port, loop_steps))
            say(
                f"  MODQN-DV whole loop: jitted {row['jitted_loop_steps_per_s']:,.0f}, host "
                f"{row['host_loop_steps_per_s']:,.0f} env steps/s ({row['loop_ratio']:.1f}x)"
            )
        rows.append(row)
    return rows
