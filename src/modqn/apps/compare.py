"""MODQN-DV and MODQN beside MORL-Baselines' Envelope and GPI-LS, trained and measured alike.

Every algorithm trains on the same environment-step budget and seeds, then plays the same
evaluation episodes (the same reset seeds) under the same weight vectors through one function
(`evaluate_policy`, which calls `eval(obs, w)`, the method MORL-Baselines' agents and
`modqn.load`'s policy share). Hypervolume, expected utility and IGD are MORL-Baselines' own
(`morl_baselines.common.performance_indicators`), computed as its `log_all_multi_policy_metrics`
does: on the Pareto-filtered discounted returns, with one reference point per environment.
MODQN(-DV) trains on the JAX port of an MO-Gymnasium env where one exists (`modqn_env_id`),
the baselines on MO-Gymnasium's env; all are evaluated on MO-Gymnasium's.

MORL-Baselines and PyTorch are the optional extra `compare` (`INSTALL`); modqn imports neither.
"""

from __future__ import annotations

import argparse
import dataclasses
import json
import random
import sys
import time
from collections.abc import Callable, Sequence
from dataclasses import dataclass
from pathlib import Path
from typing import Any

import numpy as np

INSTALL = (
    "pip install torch --index-url https://download.pytorch.org/whl/cpu"
    ' && pip install -e ".[compare]"'
)
"""The extra's install: PyTorch's CPU build first (PyPI's Linux torch is a CUDA build that
pulls several GB of nvidia-* wheels), then MORL-Baselines."""

ALGORITHMS = ("MODQN-DV", "MODQN", "Envelope", "GPI-LS")

BUFFER_BYTES_PER_TRANSITION = 2 * 50 * 50 * 1 * 4
"""MORL-Baselines' replay buffers hold obs and next_obs as float32: 20,000 bytes per Cleaner
transition, 20 GB at their default buffer_size of 1e6 (`cleaner_buffer_size`)."""


def require_extra() -> None:
    """Raise ImportError naming the install command when MORL-Baselines or PyTorch is missing."""
    missing = []
    for name in ("torch", "morl_baselines"):
        try:
            __import__(name)
        except ImportError:
            missing.append(name)
    if missing:
        raise ImportError(
            f"modqn compare needs the optional extra 'compare' ({', '.join(missing)} missing): "
            f"{INSTALL}"
        )


class ChannelsFirst:
    """Factory of a Gymnasium wrapper giving an (H, W, C) image env as (C, H, W), the layout
    MORL-Baselines' NatureCNN reads (it takes the first axis as channels); dtype unchanged."""

    def __new__(cls, env):
        import gymnasium

        class _ChannelsFirst(gymnasium.ObservationWrapper):
            def __init__(self, env):
                super().__init__(env)
                space = env.observation_space
                self.observation_space = gymnasium.spaces.Box(
                    np.moveaxis(space.low, -1, 0),
                    np.moveaxis(space.high, -1, 0),
                    dtype=space.dtype,
                )

            def observation(self, observation):
                return np.ascontiguousarray(np.moveaxis(observation, -1, 0))

        return _ChannelsFirst(env)


def channels_first(env):
    """`env` (an image env such as cleaner-v0, (50, 50, 1) uint8) seen as (1, 50, 50)."""
    return ChannelsFirst(env)


def cleaner_buffer_size(memory_bytes: float = 2e9) -> int:
    """A MORL-Baselines buffer_size for Cleaner that fits `memory_bytes` (2 GB: 100,000)."""
    return int(memory_bytes // BUFFER_BYTES_PER_TRANSITION)


@dataclass(frozen=True)
class EnvSetup:
    """One environment of the comparison: its budget and how it is measured."""

    id: str
    steps: int
    """Environment steps of training per algorithm and seed."""
    ref_point: tuple[float, ...]
    """Hypervolume reference point (discounted returns), the same for every algorithm."""
    known_front: bool = False
    """Whether `env.unwrapped.pareto_front(gamma)` gives the true front (IGD is reported)."""
    image: bool = False
    """Image observations: MORL-Baselines' agents see them channels first."""


@dataclass(frozen=True)
class Preset:
    envs: tuple[EnvSetup, ...]
    seeds: tuple[int, ...] = (0, 1)
    eval_weights: int = 16
    """Weight vectors (MORL-Baselines' `equally_spaced_weights`) every algorithm plays."""
    eval_episodes: int = 2
    """Evaluation episodes per weight vector (reset seeds eval_seed + 0, 1, ...)."""
    eu_weights: int = 100
    """Weights of the expected utility (MORL-Baselines' `num_eval_weights_for_eval` is 50)."""
    gamma: float = 0.99
    gpi_gradient_updates: int = 1
    """GPI-LS's gradient updates per step (its own default is 20)."""
    gpi_iterations: int = 10
    gpi_eval_episodes: int = 1
    """GPI-LS's episodes per weight when it picks the next weight (its default 5)."""
    net_arch: tuple[int, ...] = (256, 256, 256, 256)
    """Envelope's and GPI-LS's hidden layers (their examples' 4 x 256)."""
    batch_size: int = 64
    eval_seed: int = 12345
    algorithms: tuple[str, ...] = ALGORITHMS
    device: str = "auto"
    torch_threads: int = 1


DST = "deep-sea-treasure-v0"
MINECART = "minecart-v0"
CLEANER = "cleaner-v0"

# MORL-Baselines' own examples use these reference points: (0, -25) for DST, (0, 0, -200) for
# minecart. Cleaner's is below the worst discounted return an agent can get in 1,000 steps.
PRESETS: dict[str, Preset] = {
    "tiny": Preset(
        envs=(EnvSetup(DST, 400, (0.0, -25.0), known_front=True),),
        seeds=(0,),
        eval_weights=3,
        eval_episodes=1,
        eu_weights=10,
        gpi_iterations=2,
        net_arch=(32, 32),
        batch_size=16,
    ),
    "small": Preset(
        envs=(
            EnvSetup(DST, 5_000, (0.0, -25.0), known_front=True),
            EnvSetup(MINECART, 5_000, (0.0, 0.0, -200.0), known_front=True),
        ),
        seeds=(0, 1),
        gpi_iterations=5,
        net_arch=(128, 128),
    ),
    # Cleaner on a CPU: the small preset's settings and budget, one seed; about 16 minutes on
    # 2 cores (docs/compare.md), where the gpu preset's 100,000 steps take hours per baseline.
    "cleaner-small": Preset(
        envs=(EnvSetup(CLEANER, 5_000, (-100.0, 0.0, -100.0), image=True),),
        seeds=(0,),
        gpi_iterations=5,
        net_arch=(128, 128),
    ),
    "gpu": Preset(
        envs=(
            EnvSetup(DST, 100_000, (0.0, -25.0), known_front=True),
            EnvSetup(MINECART, 200_000, (0.0, 0.0, -200.0), known_front=True),
            EnvSetup(CLEANER, 100_000, (-100.0, 0.0, -100.0), image=True),
        ),
        seeds=(0, 1, 2, 3, 4),
        eval_weights=32,
        eval_episodes=5,
        gpi_gradient_updates=20,
        gpi_eval_episodes=5,
        batch_size=128,
    ),
}


def make_env(setup: EnvSetup, for_baselines: bool = False):
    import gymnasium
    import mo_gymnasium  # noqa: F401  (registers its ids)

    import modqn  # noqa: F401  (registers cleaner-v0)

    env = gymnasium.make(setup.id)
    return channels_first(env) if for_baselines and setup.image else env


class EpisodeLog:
    """Factory of a wrapper recording each finished episode's step count and vector return
    (the training curves of MORL-Baselines' agents, which log only to wandb), each also handed
    to `on_episode(steps, ret)` where given (the live curves of `--log`)."""

    def __new__(cls, env, rows: list, on_episode: Callable | None = None):
        import gymnasium

        class _EpisodeLog(gymnasium.Wrapper):
            def __init__(self, env):
                super().__init__(env)
                self.steps, self.ret = 0, None

            def reset(self, **kwargs):
                self.ret = None
                return self.env.reset(**kwargs)

            def step(self, action):
                obs, reward, terminated, truncated, info = self.env.step(action)
                self.steps += 1
                reward_vec = np.asarray(reward, np.float64)
                self.ret = reward_vec if self.ret is None else self.ret + reward_vec
                if terminated or truncated:
                    rows.append((self.steps, *self.ret.tolist()))
                    if on_episode is not None:
                        on_episode(self.steps, self.ret)
                    self.ret = None
                return obs, reward, terminated, truncated, info

        return _EpisodeLog(env)


def evaluate_policy(
    act: Callable[[Any, np.ndarray], int],
    env,
    weights: np.ndarray,
    episodes: int,
    seed: int,
    gamma: float,
) -> tuple[np.ndarray, np.ndarray]:
    """Returns and discounted returns [W, E, O] of `act(obs, w)` on episodes reset with seeds
    seed, seed + 1, ... under each weight vector: the same episodes for every algorithm."""
    num_obj = len(weights[0])
    returns = np.zeros((len(weights), episodes, num_obj))
    discounted = np.zeros_like(returns)
    for i, w in enumerate(weights):
        w = np.asarray(w, np.float32)
        for e in range(episodes):
            obs, _ = env.reset(seed=seed + e)
            done, discount = False, 1.0
            while not done:
                obs, reward, terminated, truncated, _ = env.step(int(act(obs, w)))
                reward = np.asarray(reward, np.float64)
                returns[i, e] += reward
                discounted[i, e] += discount * reward
                discount *= gamma
                done = terminated or truncated
    return returns, discounted


def indicators(points: np.ndarray, weights, setup: EnvSetup, preset: Preset, front=None) -> dict:
    """MORL-Baselines' hypervolume, expected utility, cardinality and IGD (where the front is
    known) of the Pareto-filtered `points` [W, O]; and modqn's mean w . R(w) over the weights
    played, the utility a user of each weight gets (`modqn.morl_metrics.expected_utility`)."""
    from morl_baselines.common.pareto import filter_pareto_dominated
    from morl_baselines.common.performance_indicators import (
        cardinality,
        expected_utility,
        hypervolume,
        igd,
    )
    from morl_baselines.common.weights import equally_spaced_weights

    from modqn.evaluation import morl_metrics

    filtered = list(filter_pareto_dominated(points))
    eu_weights = equally_spaced_weights(points.shape[1], preset.eu_weights)
    out = {
        "hypervolume": float(hypervolume(np.asarray(setup.ref_point), filtered)),
        "expected_utility": float(expected_utility(filtered, weights_set=eu_weights)),
        "utility_at_own_weight": morl_metrics.expected_utility(points, weights),
        "cardinality": int(cardinality(filtered)),
    }
    if front is not None:
        out["igd"] = float(igd(known_front=front, current_estimate=filtered))
    return out


def modqn_env_id(env_id: str) -> str:
    """The id MODQN(-DV) trains on: the JAX port of MO-Gymnasium's `env_id` where one exists
    (`modqn.envs.ports`), so that its whole loop is one jitted program; else `env_id`, through
    the host loop. The baselines and every evaluation stay on `env_id` itself."""
    from modqn.envs.ports import port_of

    port = port_of(env_id)
    return env_id if port is None else port.jax_id


def modqn_config(setup: EnvSetup, preset: Preset, steps: int, decision_values: bool):
    """MODQN(-DV) on `setup` (its JAX port where one exists: `modqn_env_id`): the quick preset
    with the shared budget, discount and exploration schedule (1 to 0.05 over half the
    budget) and the reference's reward coupling; vector envs use its MLP torso."""
    from modqn.config import Config, TrainConfig

    env_id = modqn_env_id(setup.id)
    base = Config.quick(env_id)
    # On a port the whole loop is one program and each chunk's end (a checkpoint, the logs)
    # is most of a small budget's time: 0.6 s each, 50 of them at 5,000 steps in chunks of 100.
    on_port = env_id != setup.id
    chunk = steps // 10 if steps >= 10_000 or on_port else 100
    train = dataclasses.replace(
        base.train,
        total_steps=steps,
        chunk_steps=chunk,
        replay_size=min(steps, 100_000),
        batch_size=min(preset.batch_size, 32),
        learning_starts=min(base.train.learning_starts, steps // 10),
        target_update_period=min(base.train.target_update_period, max(steps // 20, 10)),
        epsilon_decay_steps=steps // 2,
        epsilon_end=0.05,
        reward_coupling=TrainConfig.reward_coupling,  # the reference's, on every environment
        discount=preset.gamma,
        decision_values=decision_values,
        best_window=min(base.train.best_window, 10) if steps < 10_000 else base.train.best_window,
    )
    # The baselines train on the environment as it is: full starts for every side; and every
    # side is evaluated greedily (`evaluate_policy`), as the run's own evaluation then is too.
    env = dataclasses.replace(base.env, id=env_id, energy_start_spread=0.0)
    return base.replace(env=env, train=train, eval=dataclasses.replace(base.eval, epsilon=0.0))


def baseline_kwargs(name: str, setup: EnvSetup, preset: Preset, steps: int, seed: int) -> dict:
    """Constructor arguments: each algorithm's own example settings (morl-baselines'
    examples/envelope_minecart.py, gpi_pd_minecart.py) with the shared budget, discount,
    exploration schedule and seed."""
    buffer_size = min(steps, cleaner_buffer_size() if setup.image else 2_000_000)
    common = dict(
        learning_rate=3e-4,
        gamma=preset.gamma,
        batch_size=preset.batch_size,
        net_arch=list(preset.net_arch),
        buffer_size=buffer_size,
        initial_epsilon=1.0,
        final_epsilon=0.05,
        epsilon_decay_steps=steps // 2,
        learning_starts=min(100, steps // 10),
        tau=1.0,
        log=False,
        seed=seed,
        device=preset.device,
    )
    if name == "Envelope":
        return dict(
            common,
            max_grad_norm=0.1,
            envelope=True,
            gradient_updates=1,
            target_net_update_freq=min(1000, max(steps // 20, 10)),
            initial_homotopy_lambda=0.0,
            final_homotopy_lambda=1.0,
            homotopy_decay_steps=max(steps // 10, 1),
        )
    return dict(
        common,
        num_nets=2,
        max_grad_norm=None,
        per=True,  # GPILS.__init__ keeps it on; per=False fails in morl-baselines 1.3.0
        use_gpi=True,
        gradient_updates=preset.gpi_gradient_updates,
        target_net_update_freq=min(200, max(steps // 20, 10)),
    )


def baseline_curves(name: str, setup: EnvSetup, seed: int, out: Path, curves: Sequence[str]):
    """The `--log` backends of a baseline's run, in out/runs/ENV-NAME-seedS as MODQN's run
    folder is, and the `on_episode` of its `EpisodeLog` that logs each episode's returns
    under the names MODQN's runs use (`modqn.host.live_log.episode_values`)."""
    from modqn.host.loggers import BACKENDS, LogTarget

    folder = out / "runs" / f"{setup.id}-{name}-seed{seed}"
    config = {"algorithm": name, "env": {"id": setup.id}}
    target = LogTarget(folder, folder.name, (seed,), config)
    loggers = [BACKENDS[backend].open(target) for backend in curves]
    objectives: list[str] = []

    def on_episode(steps: int, ret: np.ndarray) -> None:
        if not objectives:
            objectives.extend(objective_names(setup.id, len(ret)))
        values = {f"episode/ret_{o}": float(r) for o, r in zip(objectives, ret, strict=True)}
        for logger in loggers:
            logger.log(seed, steps, values | {"episode/total": float(ret.sum())})

    return loggers, on_episode


def train_baseline(
    name: str,
    setup: EnvSetup,
    preset: Preset,
    steps: int,
    seed: int,
    out: Path | None = None,
    curves: Sequence[str] = (),
):
    """Train one MORL-Baselines agent; (agent, training curve rows, wall seconds), its
    episodes logged live to the `curves` backends."""
    import torch
    from morl_baselines.multi_policy.envelope.envelope import Envelope
    from morl_baselines.multi_policy.gpi_pd.gpi_pd import GPILS

    # Their buffers sample with NumPy's global generator, GPI-LS picks weights with random's.
    random.seed(seed)
    np.random.seed(seed)
    torch.manual_seed(seed)
    # One thread: two on this 2-core machine shared with other work ran Envelope 5x slower.
    torch.set_num_threads(preset.torch_threads)
    rows: list = []
    loggers, on_episode = baseline_curves(name, setup, seed, Path(out or "."), curves)
    env = EpisodeLog(make_env(setup, for_baselines=True), rows, on_episode if loggers else None)
    env.reset(seed=seed)
    env.action_space.seed(seed)
    start = time.perf_counter()
    if name == "Envelope":
        agent = Envelope(env, **baseline_kwargs(name, setup, preset, steps, seed))
        agent.train(total_timesteps=steps, eval_env=None, ref_point=np.asarray(setup.ref_point))
    else:
        agent = GPILS(env, **baseline_kwargs(name, setup, preset, steps, seed))
        eval_env = make_env(setup, for_baselines=True)
        eval_env.reset(seed=seed + 10_000)
        agent.train(
            total_timesteps=steps,
            eval_env=eval_env,
            ref_point=np.asarray(setup.ref_point),
            timesteps_per_iter=steps // preset.gpi_iterations,
            num_eval_episodes_for_front=preset.gpi_eval_episodes,
            checkpoints=False,
        )
    wall = time.perf_counter() - start
    for logger in loggers:
        logger.close()
    return agent, rows, wall, env.steps


def train_modqn(
    name: str,
    setup: EnvSetup,
    preset: Preset,
    steps: int,
    seed: int,
    out: Path,
    curves: Sequence[str] = (),
):
    """Train MODQN-DV or MODQN with `modqn.train` on `modqn_env_id(setup.id)`; (policy at
    the last params, curve, wall s, steps), its curves logged live to the `curves` backends."""
    import csv

    import modqn

    config = modqn_config(setup, preset, steps, decision_values=name == "MODQN-DV")
    folder = out / "runs" / f"{setup.id}-{name}-seed{seed}"
    start = time.perf_counter()
    run = modqn.train(
        config, env=config.env.id, out=folder, seeds=1, seed=seed, force=True, log=tuple(curves)
    )
    wall = time.perf_counter() - start
    # The last params, as the baselines are evaluated: "best" would select on training returns.
    policy = modqn.load(run.path, which="last")
    with open(Path(run.path) / "metrics.csv") as f:
        metrics = list(csv.DictReader(f))
    objectives = run.spec.objectives
    rows = [(int(r["env_step"]), *(float(r[f"ret_{o}"]) for o in objectives)) for r in metrics]
    return policy, rows, wall, steps


def run_comparison(
    preset: Preset,
    out: Path,
    steps: int | None = None,
    log: Callable[[str], None] = print,
    curves: Sequence[str] = (),
) -> dict:
    """Train and evaluate every algorithm of `preset` on each environment and seed; the JSON
    results (also written to out/results.json). `curves`: the backends of every run's live
    training curves (`modqn train --log`), each W&B run's config naming its `algorithm`."""
    require_extra()
    from modqn.host.loggers import check_backends

    check_backends(tuple(curves))
    # Imported before any timer: morl-baselines imports wandb and pymoo lazily in its train.
    import morl_baselines.common.evaluation  # noqa: F401
    from morl_baselines.common.weights import equally_spaced_weights

    out = Path(out)
    out.mkdir(parents=True, exist_ok=True)
    results: dict = {
        "preset": dataclasses.asdict(preset),
        "algorithms": list(preset.algorithms),
        "envs": {},
        "machine": machine(),
    }
    for setup in preset.envs:
        budget = steps or setup.steps
        env = make_env(setup)
        num_obj = env.unwrapped.reward_space.shape[0]
        front = None
        if setup.known_front:
            front = np.asarray(env.unwrapped.pareto_front(gamma=preset.gamma), np.float64)
        weights = np.asarray(equally_spaced_weights(num_obj, preset.eval_weights), np.float64)
        entry = {
            "steps": budget,
            "ref_point": list(setup.ref_point),
            "weights": weights.tolist(),
            "known_front": None if front is None else front.tolist(),
            "runs": [],
        }
        results["envs"][setup.id] = entry
        for seed in preset.seeds:
            for name in preset.algorithms:
                log(f"{setup.id}: {name}, seed {seed}, {budget} steps")
                if name.startswith("MODQN"):
                    policy, curve, wall, done = train_modqn(
                        name, setup, preset, budget, seed, out, curves
                    )
                    eval_env = make_env(setup)
                else:
                    policy, curve, wall, done = train_baseline(
                        name, setup, preset, budget, seed, out, curves
                    )
                    eval_env = make_env(setup, for_baselines=True)
                start = time.perf_counter()
                returns, discounted = evaluate_policy(
                    policy.eval,
                    eval_env,
                    weights,
                    preset.eval_episodes,
                    preset.eval_seed,
                    preset.gamma,
                )
                eval_wall = time.perf_counter() - start
                points = discounted.mean(axis=1)
                run = {
                    "algorithm": name,
                    "seed": seed,
                    "trained_on": modqn_env_id(setup.id) if name.startswith("MODQN") else setup.id,
                    "env_steps": int(done),
                    "train_seconds": wall,
                    "steps_per_second": done / wall,
                    "eval_seconds": eval_wall,
                    "returns": returns.mean(axis=1).tolist(),
                    "discounted_returns": points.tolist(),
                    "curve": [list(r) for r in curve],
                    **indicators(points, weights, setup, preset, front),
                }
                entry["runs"].append(run)
                log(
                    f"  {wall:.0f} s ({done / wall:.0f} steps/s), HV {run['hypervolume']:.4g}, "
                    f"EU {run['expected_utility']:.4g}"
                )
                (out / "results.json").write_text(json.dumps(results))
    results["table"] = summary_rows(results)
    (out / "results.json").write_text(json.dumps(results, indent=1))
    (out / "table.md").write_text(markdown_table(results))
    return results


def machine() -> dict:
    import os
    import platform

    info = {"cpus": os.cpu_count(), "platform": platform.platform()}
    try:
        import jax
        import torch

        info["jax_backend"] = jax.default_backend()
        info["torch_cuda"] = bool(torch.cuda.is_available())
        info["torch"] = torch.__version__
    except ImportError:
        pass
    return info


METRICS = (
    "hypervolume",
    "expected_utility",
    "utility_at_own_weight",
    "igd",
    "cardinality",
    "train_seconds",
    "steps_per_second",
)


def summary_rows(results: dict) -> list[dict]:
    """Per environment and algorithm: mean and std over seeds of each metric."""
    rows = []
    for env_id, entry in results["envs"].items():
        for name in results["algorithms"]:
            runs = [r for r in entry["runs"] if r["algorithm"] == name]
            if not runs:
                continue
            row = {"env": env_id, "algorithm": name, "seeds": len(runs), "steps": entry["steps"]}
            for metric in METRICS:
                values = [r[metric] for r in runs if metric in r]
                if values:
                    row[metric] = float(np.mean(values))
                    row[f"{metric}_std"] = float(np.std(values))
            rows.append(row)
    return rows


def markdown_table(results: dict) -> str:
    head = (
        "| env | algorithm | steps x seeds | hypervolume | expected utility | mean w.R(w) | IGD "
        "| Pareto points | train s | env steps/s |\n"
        "|---|---|---|---|---|---|---|---|---|---|\n"
    )

    def cell(row, metric, fmt):
        if metric not in row:
            return "n/a"
        return f"{row[metric]:{fmt}} ± {row[metric + '_std']:{fmt}}"

    lines = []
    for row in summary_rows(results):
        lines.append(
            f"| {row['env']} | {row['algorithm']} | {row['steps']:,} x {row['seeds']} | "
            f"{cell(row, 'hypervolume', '.4g')} | {cell(row, 'expected_utility', '.3g')} | "
            f"{cell(row, 'utility_at_own_weight', '.3g')} | {cell(row, 'igd', '.3g')} | "
            f"{cell(row, 'cardinality', '.1f')} | {cell(row, 'train_seconds', '.0f')} | "
            f"{cell(row, 'steps_per_second', '.0f')} |"
        )
    return head + "\n".join(lines) + "\n"


def plot(results: dict, path: Path, smooth: int = 20) -> None:
    """One row per environment: each objective's training-episode return against env steps
    (moving mean over `smooth` episodes, mean over seeds), and the evaluated discounted
    returns (first objective against the last) beside the known front."""
    import matplotlib

    matplotlib.use("Agg")
    import matplotlib.pyplot as plt

    envs = list(results["envs"].items())
    cols = max(len(entry["weights"][0]) for _, entry in envs) + 1
    fig, axes = plt.subplots(len(envs), cols, figsize=(4 * cols, 3.2 * len(envs)), squeeze=False)
    colours = dict(zip(ALGORITHMS, ("C3", "C0", "C2", "C1"), strict=True))
    for r, (env_id, entry) in enumerate(envs):
        num_obj = len(entry["weights"][0])
        spec = objective_names(env_id, num_obj)
        grid = np.linspace(0, entry["steps"], 41)[1:]
        for name in results["algorithms"]:
            runs = [run for run in entry["runs"] if run["algorithm"] == name]
            if not runs:
                continue
            curves = []
            for run in runs:
                rows = np.asarray(run["curve"], np.float64)
                if len(rows) == 0:
                    continue
                # A few long episodes (minecart's 1,000 steps) keep their own points.
                width = max(1, min(smooth, len(rows) // 5))
                kernel = np.ones(width) / width
                smoothed = np.stack(
                    [np.convolve(rows[:, 1 + o], kernel, mode="valid") for o in range(num_obj)], 1
                )
                at = rows[len(kernel) - 1 :, 0]
                curves.append(
                    np.stack([np.interp(grid, at, smoothed[:, o]) for o in range(num_obj)], 1)
                )
            if curves:
                mean = np.mean(curves, axis=0)
                for o in range(num_obj):
                    axes[r, o].plot(grid, mean[:, o], color=colours.get(name), label=name)
            points = np.asarray([run["discounted_returns"] for run in runs])  # [S, W, O]
            axes[r, num_obj].scatter(
                points[..., 0].ravel(),
                points[..., -1].ravel(),
                color=colours.get(name),
                label=name,
                alpha=0.6,
                s=14,
            )
        for o in range(num_obj):
            axes[r, o].set_title(f"{env_id}: {spec[o]} (training episodes)", fontsize=9)
            axes[r, o].set_xlabel("environment steps")
        if entry["known_front"] is not None:
            front = np.asarray(entry["known_front"])
            axes[r, num_obj].scatter(
                front[:, 0], front[:, -1], marker="x", color="k", label="true front", s=18
            )
        axes[r, num_obj].set_title(f"{env_id}: evaluated (discounted)", fontsize=9)
        axes[r, num_obj].set_xlabel(spec[0])
        axes[r, num_obj].set_ylabel(spec[-1])
        axes[r, num_obj].legend(fontsize=7)
        axes[r, 0].legend(fontsize=7)
        for o in range(num_obj + 1, cols):
            axes[r, o].axis("off")
    fig.tight_layout()
    path.parent.mkdir(parents=True, exist_ok=True)
    fig.savefig(path, dpi=110)
    plt.close(fig)


def objective_names(env_id: str, count: int) -> list[str]:
    """The objectives' names, as training reads them (`modqn.host.runner.env_spec`: a JAX
    environment's spec, cleaner-v0's ca, fc, rg, else the Gymnasium adapter's)."""
    try:
        from modqn.config import Config, EnvConfig
        from modqn.host.runner import env_spec

        return list(env_spec(Config(env=EnvConfig(id=env_id))).objectives)
    except Exception:  # a name is only a label here
        return [f"objective {i}" for i in range(count)]


def main(argv: Sequence[str] | None = None) -> int:
    parser = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    parser.add_argument("--preset", choices=sorted(PRESETS), default="small")
    parser.add_argument("--envs", nargs="+", help="environment ids of the preset to run")
    parser.add_argument("--seeds", type=int, nargs="+", help="seeds (default: the preset's)")
    parser.add_argument("--steps", type=int, help="steps per algorithm and seed, every env")
    parser.add_argument("--algorithms", nargs="+", choices=ALGORITHMS)
    parser.add_argument("--out", type=Path, default=Path("runs/compare"))
    parser.add_argument("--figure", type=Path, help="figure path (default: OUT/compare.png)")
    parser.add_argument(
        "--report", type=Path, help="only write the table and figure of this results.json"
    )
    parser.add_argument(
        "--log",
        nargs="+",
        default=(),
        help="live training curves of every run, as modqn train --log: tensorboard, wandb",
    )
    args = parser.parse_args(argv)
    if args.report:
        results = json.loads(args.report.read_text())
        (args.report.parent / "table.md").write_text(markdown_table(results))
        plot(results, args.figure or args.report.parent / "compare.png")
        print(markdown_table(results))
        return 0
    try:
        require_extra()
    except ImportError as error:
        print(error, file=sys.stderr)
        return 2
    preset = PRESETS[args.preset]
    if args.envs:
        known = {s.id: s for s in preset.envs}
        unknown = [e for e in args.envs if e not in known]
        if unknown:
            parser.error(f"--envs: {unknown} not in preset {args.preset} ({', '.join(known)})")
        preset = dataclasses.replace(preset, envs=tuple(known[e] for e in args.envs))
    if args.seeds:
        preset = dataclasses.replace(preset, seeds=tuple(args.seeds))
    if args.algorithms:
        preset = dataclasses.replace(preset, algorithms=tuple(args.algorithms))
    start = time.perf_counter()
    from modqn.config import ConfigError

    try:
        results = run_comparison(preset, args.out, steps=args.steps, curves=args.log)
    except ConfigError as error:
        print(f"compare: error: {error}", file=sys.stderr)
        return 2
    figure = args.figure or args.out / "compare.png"
    plot(results, figure)
    print(markdown_table(results))
    print(f"{time.perf_counter() - start:.0f} s in all; {args.out}/results.json, {figure}")
    return 0


__all__ = [
    "ALGORITHMS",
    "INSTALL",
    "PRESETS",
    "ChannelsFirst",
    "EnvSetup",
    "Preset",
    "channels_first",
    "cleaner_buffer_size",
    "evaluate_policy",
    "main",
    "modqn_env_id",
    "run_comparison",
]
