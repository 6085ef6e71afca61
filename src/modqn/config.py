"""Configuration: frozen dataclasses with one-line field docs (the CLI's --help), and presets.

Each field's type carries its constraints (`modqn.constraints`), checked at construction;
checks between fields are written out in `__post_init__`.
"""

from __future__ import annotations

import dataclasses
import json
from collections.abc import Mapping
from dataclasses import dataclass, field
from typing import Annotated, Literal, get_args

import annotated_types as at
from tyro.constructors import PrimitiveConstructorSpec

from modqn.constraints import (
    SEED_LIMIT,
    ConfigError,
    Count,
    FiniteFloat,
    Index,
    NonNegativeFloat,
    PositiveFloat,
    Priority,
    Probability,
    Seed,
    check_fields,
    check_objectives,
    check_priorities,
    parse_module_sources,
    require,
)
from modqn.constraints import check_count as check_count  # re-exported: callers import it here
from modqn.constraints import check_probability as check_probability
from modqn.envs.cleaner.types import ChargerCount, EnvParams, check_count_range


def module_sources_arg(path_type: type) -> PrimitiveConstructorSpec:
    """tyro's parsing of `OBJECTIVE=RUN_DIR ...` into {objective: path_type(run folder)}, as
    `parse_module_sources` reads them: the syntax of `--swap` and `--train.init-modules`
    (tyro's error names the flag)."""

    def from_items(items: list[str]) -> dict:
        try:
            return {k: path_type(v) for k, v in parse_module_sources(items, "flag").items()}
        except ConfigError as error:
            raise ValueError(str(error).removeprefix("flag: ")) from None

    return PrimitiveConstructorSpec(
        nargs="*",
        metavar="OBJECTIVE=RUN_DIR",
        instance_from_str=from_items,
        is_instance=lambda value: isinstance(value, Mapping),
        str_from_instance=lambda sources: [f"{k}={v}" for k, v in sources.items()],
    )


# Choices: each a Literal, its names `get_args` of it.
Padding = Literal["SAME", "VALID"]
Trunk = Literal["separate", "shared"]
Layout = Literal["auto", "unrolled", "stacked", "fused"]
Conv = Literal["auto", "flax", "im2col", "lax", "mixed"]
Exploration = Literal["per_objective", "epsilon_greedy"]
GradClip = Literal["per_tensor", "global"]
DecisionValueLosses = Literal["variant", "always"]
SeedLayout = Literal["auto", "vmap", "map"]
Preset = Literal["paper", "quick", "smoke"]
PrioritySets = Literal["default", "paper", "family"]
PRESETS: tuple[str, ...] = get_args(Preset)


@dataclass(frozen=True)
class EnvConfig:
    """The environment of a run: its id, and the rules a run may change (Cleaner's take the
    types and defaults of its `EnvParams`)."""

    id: Annotated[str, at.MinLen(1)] = "cleaner-v0"
    """Environment id: a JAX environment (cleaner-v0, corridor-v0, grid-v0, battery-v0, or
    package.module:factory) trains in the jitted loop, any Gymnasium id in the host loop."""
    max_steps: Count | None = None
    """Episode truncation length (None: the environment's own, Cleaner's EnvParams.max_steps)."""
    min_chargers: ChargerCount = EnvParams.min_chargers
    """Cleaner: fewest chargers per layout."""
    max_chargers: ChargerCount = EnvParams.max_chargers
    """Cleaner: most chargers per layout (the reference's 2; the paper's text says 3)."""
    objectives: tuple[str, ...] = ()
    """Learn only these of the environment's objectives (empty: all); a single one trains the
    single-objective agent that a module alone is measured against."""
    energy_start_spread: Annotated[float, at.Interval(ge=0, lt=1)] = 0.0
    """Cleaner (and a factory of one's own, such as modqn.envs.toy:make_battery), training
    episodes only: exploring starts, energy uniform in [1 - spread, 1] of a full battery at
    each start (0: full, as the paper); evaluation always starts full."""

    def __post_init__(self) -> None:
        check_fields(self, "env")
        check_count_range(self, "chargers", "env.")
        if not self.takes_cleaner_options:
            for name in CLEANER_OPTIONS:
                require(
                    getattr(self, name) == getattr(EnvParams, name),
                    f"env.{name}",
                    f"a Cleaner option, which {self.id} does not take (got {getattr(self, name)})",
                )

    def for_evaluation(self) -> EnvConfig:
        """The environment that evaluation plays: the training-only choices undone."""
        return dataclasses.replace(self, energy_start_spread=0.0)

    @property
    def takes_cleaner_options(self) -> bool:
        """cleaner-v0 reads Cleaner's options, and so may a factory of one's own
        (`module:factory`, which gets the whole EnvConfig); other environments have none."""
        return self.id == "cleaner-v0" or ":" in self.id

    def to_dict(self) -> dict:
        """The fields that apply to this environment: Cleaner's options only where it takes them."""
        data = dataclasses.asdict(self)
        if not self.takes_cleaner_options:
            for name in CLEANER_OPTIONS:
                del data[name]
        return data


CLEANER_OPTIONS = ("min_chargers", "max_chargers", "energy_start_spread")
"""EnvConfig's fields that only Cleaner reads; a run on another environment leaves them out of
its config.json (and an older one's, which holds them at their defaults, still reads)."""


@dataclass(frozen=True)
class NetworkConfig:
    """The per-objective dueling networks (section "MODQN-DV implementation")."""

    padding: Padding = "SAME"
    """Convolution padding: SAME as the reference (3,136 features), VALID is 4.6x cheaper."""
    border: Index = 0
    """Zero pixels added on each side of the 50x50 observation before the convolutions. VALID
    padding alone never sees its last 6 rows and columns, where the agent's body shows its
    energy; a border of 1 (52x52 in, maps 12, 5, 3, 576 features) lets it see every pixel."""
    hidden: Count = 128
    """Units of the hidden layer of each dueling stream."""
    mlp: tuple[Count, ...] = (64, 64)
    """Hidden layers of the torso for vector observations (images use the convolutions)."""
    trunk: Trunk = "separate"
    """'separate': one convolutional stack per objective (the paper); 'shared': one for all."""
    layout: Layout = "auto"
    """Per-objective networks: a Python loop, vmapped stacked params, or fused first layers."""
    conv: Conv = "auto"
    """Convolution: flax's Conv, im2col, lax's (one per seed under vmap), mixed (lax, im2col)."""

    @property
    def view(self) -> tuple[str, int]:
        """(padding, border): how the networks read the observation. A module's weights fit
        only the view it was trained on, and two borders can give the same shapes."""
        return (self.padding, self.border)

    def __post_init__(self) -> None:
        check_fields(self, "network")


def learns_decision_values(decision_values, decision_value_losses: str):
    """Whether a variant trains its decision values: MODQN-DV always, MODQN only with
    `decision_value_losses` 'always'. `decision_values` is a bool, or an array in a program."""
    return decision_values | (decision_value_losses == "always")


@dataclass(frozen=True)
class TrainConfig:
    """Learning hyperparameters (the paper's table, plus the reference's unstated choices)."""

    total_steps: Count = 1_000_000
    """Environment steps per seed."""
    num_envs: Count = 1
    """Parallel environments per seed (the paper: 1)."""
    replay_size: Count = 10_000
    """Replay memory capacity, in transitions."""
    batch_size: Count = 32
    """Minibatch size of each gradient update."""
    learning_rate: PositiveFloat = 1e-4
    """Adam step size (the reference's 1e-4; the paper's table says 1e-3)."""
    adam_eps: PositiveFloat = 1e-8
    """Adam epsilon."""
    discount: Probability = 0.99
    """Discount gamma of every objective and of the decision values."""
    target_update_period: Count = 1_000
    """Environment steps between hard target-network updates."""
    train_period: Count = 4
    """Environment steps between gradient updates."""
    learning_starts: Index = 10_000
    """Environment steps of warm-up before the first gradient update."""
    epsilon_start: Probability = 1.0
    """Exploration probability at step 0."""
    epsilon_end: Probability = 0.1
    """Exploration probability after the decay."""
    epsilon_decay_steps: Count = 100_000
    """Environment steps of the linear epsilon decay."""
    exploration: Exploration = "per_objective"
    """'per_objective': each Q-vector replaced by U[-1,1] with prob. epsilon (the reference)."""
    huber: bool = True
    """Huber (the reference) instead of squared TD errors."""
    max_grad_norm: Annotated[float, at.Ge(0)] = 10.0
    """Gradient-norm clip (0 or inf disables)."""
    grad_clip: GradClip = "per_tensor"
    """'per_tensor': each gradient array apart (the reference's baselines DQN); 'global': all."""
    reward_coupling: FiniteFloat = 0.1
    """Each objective learns from r_i + coupling * sum_j r_j (the reference's 0.1)."""
    decision_values: bool = True
    """True: MODQN-DV. False: MODQN, every d_i = 1 when acting."""
    decision_value_losses: DecisionValueLosses = "variant"
    """'variant': MODQN-DV learns its decision values and MODQN does not (the paper, section
    "Evaluation": in MODQN "decision values were disabled during training"), so MODQN's
    networks learn from their Q losses alone; 'always': MODQN's decision-value heads and
    scalings learn as MODQN-DV's do and only the acting differs."""
    priorities: tuple[Priority, ...] = ()
    """Priorities p_i used while training, one per objective (empty: all 1, as the paper)."""
    mu_scale: NonNegativeFloat = 0.01
    """Scale of the tie-breaking random vector mu in q_sigma."""
    init_modules: Annotated[dict[str, str], module_sources_arg(str)] = field(
        default_factory=dict,
        hash=False,  # a dict has no hash; equality still compares it
    )
    """OBJECTIVE=RUN_DIR: start that objective's module from another run's best checkpoint
    (in Python, {objective: run folder})."""
    frozen: tuple[str, ...] = ()
    """Objectives (by short name) whose modules do not learn: they act as loaded."""
    seed_layout: SeedLayout = "auto"
    """How the seeds of one run share a program: 'vmap' batches them (wide kernels: GPUs);
    'map' runs them one after another in a `lax.map` (a seed then trains bit for bit as it
    would with any other number of seeds beside it); 'auto': map on CPU, where batched seeds
    cost more per seed (docs/performance.md), vmap elsewhere."""
    chunk_steps: Count = 10_000
    """Environment steps per jitted chunk (progress, metrics, checkpoints and model selection in
    between: the reference checked its best model every 10,000 steps, the paper preset's value)."""
    keep_checkpoints: Count = 3
    """Periodic checkpoints kept; the best params are kept for each of them (and one more)."""
    best_window: Count = 100
    """Model selection: best mean total reward over this many recent episodes."""

    @property
    def learns_decision_values(self) -> bool:
        """Whether training this config trains the decision-value heads and scalings."""
        return bool(learns_decision_values(self.decision_values, self.decision_value_losses))

    def __post_init__(self) -> None:
        modules = parse_module_sources(self.init_modules, "train.init_modules")
        object.__setattr__(self, "init_modules", modules)
        if self.priorities:  # floats, whatever numbers were given
            priorities = check_priorities(self.priorities, "train.priorities")
            object.__setattr__(self, "priorities", priorities)
        check_fields(self, "train")
        object.__setattr__(self, "frozen", check_objectives(self.frozen, "train.frozen"))
        require(
            self.batch_size <= self.replay_size,
            "train.batch_size",
            f"{self.batch_size} is larger than train.replay_size {self.replay_size}",
        )
        require(
            self.train_period % self.num_envs == 0 or self.num_envs % self.train_period == 0,
            "train.num_envs",
            f"{self.num_envs} must divide or be a multiple of train_period {self.train_period}",
        )
        require(
            self.chunk_steps % self.num_envs == 0,
            "train.chunk_steps",
            f"{self.chunk_steps} must be a multiple of train.num_envs {self.num_envs}",
        )
        require(
            self.total_steps % self.chunk_steps == 0,
            "train.total_steps",
            f"{self.total_steps} must be a multiple of train.chunk_steps {self.chunk_steps}",
        )

    def priorities_for(self, objectives: tuple[str, ...]) -> tuple[float, ...]:
        """The training priorities of an environment with these objectives (all 1 if unset)."""
        if not self.priorities:
            return (1.0,) * len(objectives)
        return check_priorities(self.priorities, "train.priorities", objectives)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation protocol (section "Experiments")."""

    episodes: Count = 100
    """Episodes per model and priority set."""
    seed: Seed = 12345
    """Evaluation key: episode i draws its layout from this key and i, for
    every run and set."""
    max_steps: Count = 2000
    """Step limit of an evaluation episode."""
    epsilon: Probability = 0.0
    """Probability of a uniformly random action at each evaluation step (0: greedy, as the
    paper). Where an action can leave the state as it is (a cart at rest against a wall), a
    greedy policy whose Q-values differ by less than their error repeats it to the step limit;
    DQN's own evaluations played with 0.05 (docs/results.md, "Off Cleaner")."""

    def __post_init__(self) -> None:
        check_fields(self, "eval")


_DEEP_SEA_TREASURE = {"discount": 0.95}
_MINECART = {
    "total_steps": 1_000_000,
    "replay_size": 1_000_000,
    "chunk_steps": 50_000,
    "learning_starts": 10_000,
    "epsilon_decay_steps": 100_000,
}
QUICK_TRAIN = {
    "deep-sea-treasure-v0": _DEEP_SEA_TREASURE,
    "deep-sea-treasure-jax-v0": _DEEP_SEA_TREASURE,
    "minecart-v0": _MINECART,
    "minecart-jax-v0": _MINECART,
}
"""The quick preset's training values made for an environment (`Config.quick`)."""
QUICK_EVAL = {"minecart-v0": {"epsilon": 0.05}, "minecart-jax-v0": {"epsilon": 0.05}}
"""The quick preset's evaluation values made for an environment (`Config.quick`)."""


@dataclass(frozen=True)
class Config:
    """One training run: environment, networks, learning and evaluation settings."""

    env: EnvConfig = field(default_factory=EnvConfig)
    network: NetworkConfig = field(default_factory=NetworkConfig)
    train: TrainConfig = field(default_factory=TrainConfig)
    eval: EvalConfig = field(default_factory=EvalConfig)
    preset: str = "custom"
    """Preset every setting starts from (paper, quick, smoke), before the other flags."""

    def __post_init__(self) -> None:
        for name in ("frozen", "init_modules"):
            require(
                not getattr(self.train, name) or self.network.trunk == "separate",
                f"train.{name}",
                "modules are independent networks only with network.trunk='separate'",
            )

    def check_for(self, spec) -> None:
        """Refuse what this config says about objectives that the environment `spec` (an
        `modqn.envs.EnvSpec`) does not have, naming the field and the env's objectives."""
        objectives = spec.objectives
        self.train.priorities_for(objectives)
        frozen = check_objectives(self.train.frozen, "train.frozen", objectives)
        parse_module_sources(self.train.init_modules, "train.init_modules", objectives)
        require(
            len(frozen) < len(objectives),
            "train.frozen",
            f"every module of {spec.id} is frozen ({', '.join(frozen)}): nothing would learn",
        )

    @staticmethod
    def paper(env_id: str = "cleaner-v0") -> Config:
        """The paper's table plus the reference's choices: 1M steps, SAME padding, lr 1e-4."""
        return Config(env=EnvConfig(id=env_id), preset="paper")

    @staticmethod
    def quick(env_id: str = "cleaner-v0") -> Config:
        """Learns visibly on a 2-core CPU in about 15 minutes per seed (VALID padding, with a
        border of 1 so that the networks see the whole view, the agent's energy included).

        Deviations from the paper let each module, the recharging one included, learn its own
        behaviour in a tenth of the paper's budget (docs/results.md, "Each module alone"):
        - the replay memory holds 100,000 transitions, so that the rare ones of a low battery
          reaching a charger stay in it for the whole run instead of for 5 episodes;
        on Cleaner (`env_id`):
        - training episodes start with energy uniform in [0.1, 1] (exploring starts;
          evaluation starts full);
        - the reward coupling is 0.3: at gamma 0.99 a full battery's whole stake in rg is
          0.0075, so the recharging module's choices at high energy come from the coupled
          rewards, and at the reference's 0.1 they are too small to be learned in this budget;
        on every environment:
        - exploration ends at epsilon 0.3, so that each module's own choice leads the
          combined one in more of the steps it learns from;
        and made for an environment (`QUICK_TRAIN`; docs/results.md, "Off Cleaner"):
        - on deep-sea-treasure the discount is 0.95: at 0.99 the Q-values of a
          single-objective DQN grow past twice the best return and its greedy policy stops
          at the map's edge;
        - on minecart, 1,000,000 steps and a replay memory that holds them all: the combined
          policy stops leaving home once exploration decays, so the ore modules learn from
          the trips of the first, exploring, steps, which a memory of 100,000 forgets;
        - on minecart, evaluation epsilon 0.05 (`QUICK_EVAL`): a cart at rest against a wall
          stays there under an action whose Q-value is within (1 - gamma) V of the best,
          and a greedy policy repeats that action to the step limit.
        Evaluated over the paper's 100 episodes per model and priority set: over 20, the
        layouts' noise alone moved the random policy's recharging return by 7 points."""
        cleaner = env_id == "cleaner-v0"
        train = TrainConfig(
            total_steps=100_000,
            replay_size=100_000,
            learning_rate=2.5e-4,
            learning_starts=5_000,
            epsilon_decay_steps=40_000,
            epsilon_end=0.3,
            reward_coupling=0.3 if cleaner else TrainConfig.reward_coupling,
            target_update_period=1_000,
            chunk_steps=5_000,
        )
        return Config(
            env=EnvConfig(id=env_id, energy_start_spread=0.9 if cleaner else 0.0),
            network=NetworkConfig(padding="VALID", border=1),
            train=dataclasses.replace(train, **QUICK_TRAIN.get(env_id, {})),
            eval=EvalConfig(episodes=100, max_steps=1000, **QUICK_EVAL.get(env_id, {})),
            preset="quick",
        )

    @staticmethod
    def smoke(env_id: str = "cleaner-v0") -> Config:
        """Seconds, for CI: tiny everything, end to end."""
        return Config(
            env=EnvConfig(id=env_id, max_steps=100),
            network=NetworkConfig(padding="VALID", hidden=16),
            train=TrainConfig(
                total_steps=400,
                replay_size=200,
                batch_size=8,
                learning_starts=100,
                target_update_period=50,
                epsilon_decay_steps=200,
                chunk_steps=100,
                best_window=2,
            ),
            eval=EvalConfig(episodes=2, max_steps=50),
            preset="smoke",
        )

    @staticmethod
    def preset_named(name: str, env_id: str | None = None) -> Config:
        """The preset `name` made for the environment `env_id` (default: Cleaner): a preset
        may set some values per environment (`Config.quick`)."""
        require(name in PRESETS, "preset", f"unknown {name!r}, choose one of {', '.join(PRESETS)}")
        return getattr(Config, name)(env_id or "cleaner-v0")

    def replace(self, **sections) -> Config:
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict:
        """The JSON of a run's config.json; train.init_modules as OBJECTIVE=RUN_DIR items, the
        command line's syntax."""
        data = {"version": CONFIG_VERSION, **dataclasses.asdict(self), "env": self.env.to_dict()}
        data["train"]["init_modules"] = [f"{k}={v}" for k, v in self.train.init_modules.items()]
        return data

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @staticmethod
    def from_dict(data: dict) -> Config:
        """The config of a `to_dict` dict (a run's config.json), of any format `migrate` reads."""
        try:
            data = migrate(data)
            return Config(
                env=EnvConfig(**data["env"]),
                network=NetworkConfig(**data["network"]),
                train=TrainConfig(**data["train"]),
                eval=EvalConfig(**data["eval"]),
                preset=data.get("preset", "custom"),
            )
        except (KeyError, TypeError, AttributeError) as error:
            raise ConfigError(f"config: malformed config data ({error})") from error


CONFIG_VERSION = 2
"""The format of `Config.to_dict` (a run's config.json); `migrate` reads the older one."""


def migrate(data: dict) -> dict:
    """A config dict of an older format in the current one. Format 1 (no "version") lacks
    four fields, whose behaviour it trained with is kept: gradients clipped by their global
    norm, MODQN's decision values learned, seeds vmapped; and its eval seed may be a negative
    int32, whose key is that of the uint32 2**32 + seed."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    version = data.pop("version", 1)
    if version == CONFIG_VERSION:
        return data
    require(version == 1, "config", f"format version {version!r} is not one modqn reads (1, 2)")
    train = data.get("train", {})
    train.setdefault("grad_clip", "global")
    train.setdefault("decision_value_losses", "always")
    train.setdefault("seed_layout", "vmap")
    seed = data.get("eval", {}).get("seed")
    if isinstance(seed, int) and -(2**31) <= seed < 0:
        data["eval"]["seed"] = seed % SEED_LIMIT
    return data
