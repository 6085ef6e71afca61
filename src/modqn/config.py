"""Configuration: frozen dataclasses with one-line field docs (the CLI's --help), and presets."""

from __future__ import annotations

import dataclasses
import json
import math
from dataclasses import dataclass, field
from typing import Literal


class ConfigError(ValueError):
    """A configuration value is invalid; the message names the field."""


def _require(ok: bool, field_name: str, message: str) -> None:
    if not ok:
        raise ConfigError(f"{field_name}: {message}")


# Step counts, periods and sizes reach jitted code as int32; seeds (training's and the
# evaluation's) lie in [0, SEED_LIMIT): a key's seed is a uint32.
INT32_MAX = 2**31 - 1
SEED_LIMIT = 2**32


def _require_int32(section: object, prefix: str, exempt: tuple[str, ...] = ()) -> None:
    """Every integer field of a config section but `exempt` fits the int32 it becomes in
    jitted code."""
    for f in dataclasses.fields(section):
        if f.name in exempt:
            continue
        value = getattr(section, f.name)
        if isinstance(value, int) and not isinstance(value, bool):
            _require(
                abs(value) <= INT32_MAX,
                f"{prefix}.{f.name}",
                f"must be at most {INT32_MAX} (an int32 in the compiled program), got {value}",
            )


def check_count(value: int, field_name: str, minimum: int = 1) -> int:
    """An integer count or index given by the user: at least `minimum` (1 or 0) and an int32."""
    lowest = "positive" if minimum == 1 else "non-negative" if minimum == 0 else f">= {minimum}"
    _require(value >= minimum, field_name, f"must be {lowest}, got {value}")
    _require(
        value <= INT32_MAX,
        field_name,
        f"must be at most {INT32_MAX} (an int32 in the compiled program), got {value}",
    )
    return value


def _require_finite(section: object, prefix: str, names: tuple[str, ...]) -> None:
    for name in names:
        value = getattr(section, name)
        _require(math.isfinite(value), f"{prefix}.{name}", f"must be finite, got {value}")


MAX_PRIORITY = 1e30
"""The largest priority: q_sigma sums p_i d_i scale(q_i) in float32 (at most 3.4e38)."""


def check_priorities(
    priorities, field_name: str = "priorities", objectives: tuple[str, ...] | None = None
) -> tuple[float, ...]:
    """Validate one priority vector: one finite, non-negative weight per objective (of the
    environment's `objectives`, when given), each at most MAX_PRIORITY."""
    try:
        values = tuple(float(p) for p in priorities)
    except (TypeError, ValueError) as error:
        raise ConfigError(f"{field_name}: expected numbers, got {priorities!r}") from error
    _require(len(values) > 0, field_name, "expected one weight per objective, got none")
    if objectives is not None:
        _require(
            len(values) == len(objectives),
            field_name,
            f"expected {len(objectives)} weights ({', '.join(objectives)}), got "
            f"{len(values)}: {values}",
        )
    _require(all(math.isfinite(p) for p in values), field_name, f"must be finite, got {values}")
    _require(all(p >= 0 for p in values), field_name, f"must be non-negative, got {values}")
    _require(
        all(p <= MAX_PRIORITY for p in values),
        field_name,
        f"must be at most {MAX_PRIORITY:g} (q_sigma is summed in float32), got {values}",
    )
    return values


def _not_a_string(items, field_name: str, what: str) -> None:
    _require(not isinstance(items, str), field_name, f"expected a list of {what}, got {items!r}")


def check_objectives(
    names, field_name: str, objectives: tuple[str, ...] | None = None
) -> tuple[str, ...]:
    """Validate objective names, each at most once; with the environment's `objectives`, each
    one of them, returned in objective order."""
    _not_a_string(names, field_name, "objectives")
    names = tuple(str(n) for n in names)
    _require(len(set(names)) == len(names), field_name, f"an objective is repeated: {names}")
    if objectives is None:
        return names
    for name in names:
        _require(
            name in objectives,
            field_name,
            f"unknown objective {name!r}, use {', '.join(objectives)}",
        )
    return tuple(sorted(names, key=objectives.index))


def parse_module_sources(
    items, field_name: str, objectives: tuple[str, ...] | None = None
) -> dict[str, str]:
    """('fc=runs/other', ...) -> {'fc': 'runs/other'}: one run folder per objective module."""
    _not_a_string(items, field_name, "OBJECTIVE=RUN_DIR items")
    sources = {}
    for item in items:
        objective, sep, path = str(item).partition("=")
        objective, path = objective.strip(), path.strip()
        _require(bool(sep and path), field_name, f"expected OBJECTIVE=RUN_DIR, got {item!r}")
        check_objectives([*sources, objective], field_name, objectives)
        sources[objective] = path
    return sources


@dataclass(frozen=True)
class EnvConfig:
    """The environment of a run: its id, and the rules a run may change."""

    id: str = "cleaner-v0"
    """Environment id: a JAX environment (cleaner-v0, corridor-v0, grid-v0, or
    package.module:factory) trains in the jitted loop, any Gymnasium id in the host loop."""
    max_steps: int | None = None
    """Episode truncation length (None: the environment's own; Cleaner's is 2000)."""
    min_chargers: int = 1
    """Cleaner: fewest chargers per layout."""
    max_chargers: int = 2
    """Cleaner: most chargers per layout (the reference's 2; the paper's text says 3)."""

    def __post_init__(self) -> None:
        _require_int32(self, "env")
        _require(isinstance(self.id, str) and bool(self.id), "env.id", f"got {self.id!r}")
        _require(
            self.max_steps is None or self.max_steps > 0,
            "env.max_steps",
            f"must be positive, got {self.max_steps}",
        )
        _require(
            1 <= self.min_chargers <= self.max_chargers <= 3,
            "env.min_chargers/max_chargers",
            f"need 1 <= min <= max <= 3, got {self.min_chargers}..{self.max_chargers}",
        )


@dataclass(frozen=True)
class NetworkConfig:
    """The per-objective dueling networks (section "MODQN-DV implementation")."""

    padding: Literal["SAME", "VALID"] = "SAME"
    """Convolution padding: SAME as the reference (3,136 features), VALID is 4.6x cheaper."""
    border: int = 0
    """Zero pixels added on each side of the 50x50 observation before the convolutions. VALID
    padding alone never sees its last 6 rows and columns, where the agent's body shows its
    energy; a border of 1 (52x52 in, maps 12, 5, 3, 576 features) lets it see every pixel."""
    hidden: int = 128
    """Units of the hidden layer of each dueling stream."""
    mlp: tuple[int, ...] = (64, 64)
    """Hidden layers of the torso for vector observations (images use the convolutions)."""
    trunk: Literal["separate", "shared"] = "separate"
    """'separate': one convolutional stack per objective (the paper); 'shared': one for all."""
    layout: Literal["auto", "unrolled", "stacked", "fused"] = "auto"
    """Per-objective networks: a Python loop, vmapped stacked params, or fused first layers."""
    conv: Literal["auto", "flax", "im2col", "lax", "mixed"] = "auto"
    """Convolution: flax's Conv, im2col, lax's (one per seed under vmap), mixed (lax, im2col)."""

    @property
    def view(self) -> tuple[str, int]:
        """(padding, border): how the networks read the observation. A module's weights fit
        only the view it was trained on, and two borders can give the same shapes."""
        return (self.padding, self.border)

    def __post_init__(self) -> None:
        _require_int32(self, "network")
        _require(self.padding in ("SAME", "VALID"), "network.padding", f"got {self.padding!r}")
        _require(self.hidden > 0, "network.hidden", f"must be positive, got {self.hidden}")
        object.__setattr__(self, "mlp", tuple(self.mlp))
        _require(
            all(isinstance(n, int) and n > 0 for n in self.mlp),
            "network.mlp",
            f"must be positive layer sizes, got {self.mlp}",
        )
        _require(
            isinstance(self.border, int) and not isinstance(self.border, bool) and self.border >= 0,
            "network.border",
            f"must be a non-negative integer, got {self.border!r}",
        )
        _require(self.trunk in ("separate", "shared"), "network.trunk", f"got {self.trunk!r}")
        _require(
            self.layout in ("auto", "unrolled", "stacked", "fused"),
            "network.layout",
            f"must be auto, unrolled, stacked or fused, got {self.layout!r}",
        )
        _require(
            self.conv in ("auto", "flax", "im2col", "lax", "mixed"),
            "network.conv",
            f"must be auto, flax, im2col, lax or mixed, got {self.conv!r}",
        )


def learns_decision_values(decision_values, decision_value_losses: str):
    """Whether a variant trains its decision values: MODQN-DV always, MODQN only with
    `decision_value_losses` 'always'. `decision_values` is a bool, or an array in a program."""
    return decision_values | (decision_value_losses == "always")


@dataclass(frozen=True)
class TrainConfig:
    """Learning hyperparameters (the paper's table, plus the reference's unstated choices)."""

    total_steps: int = 1_000_000
    """Environment steps per seed."""
    num_envs: int = 1
    """Parallel environments per seed (the paper: 1)."""
    replay_size: int = 10_000
    """Replay memory capacity, in transitions."""
    batch_size: int = 32
    """Minibatch size of each gradient update."""
    learning_rate: float = 1e-4
    """Adam step size (the reference's 1e-4; the paper's table says 1e-3)."""
    adam_eps: float = 1e-8
    """Adam epsilon."""
    discount: float = 0.99
    """Discount gamma of every objective and of the decision values."""
    target_update_period: int = 1_000
    """Environment steps between hard target-network updates."""
    train_period: int = 4
    """Environment steps between gradient updates."""
    learning_starts: int = 10_000
    """Environment steps of warm-up before the first gradient update."""
    epsilon_start: float = 1.0
    """Exploration probability at step 0."""
    epsilon_end: float = 0.1
    """Exploration probability after the decay."""
    epsilon_decay_steps: int = 100_000
    """Environment steps of the linear epsilon decay."""
    exploration: Literal["per_objective", "epsilon_greedy"] = "per_objective"
    """'per_objective': each Q-vector replaced by U[-1,1] with prob. epsilon (the reference)."""
    huber: bool = True
    """Huber (the reference) instead of squared TD errors."""
    max_grad_norm: float = 10.0
    """Gradient-norm clip (0 or inf disables)."""
    grad_clip: Literal["per_tensor", "global"] = "per_tensor"
    """'per_tensor': each gradient array apart (the reference's baselines DQN); 'global': all."""
    reward_coupling: float = 0.1
    """Each objective learns from r_i + coupling * sum_j r_j (the reference's 0.1)."""
    decision_values: bool = True
    """True: MODQN-DV. False: MODQN, every d_i = 1 when acting."""
    decision_value_losses: Literal["variant", "always"] = "variant"
    """'variant': MODQN-DV learns its decision values and MODQN does not (the paper, section
    "Evaluation": in MODQN "decision values were disabled during training"), so MODQN's
    networks learn from their Q losses alone; 'always': MODQN's decision-value heads and
    scalings learn as MODQN-DV's do and only the acting differs (runs written before this
    field existed trained that way)."""
    priorities: tuple[float, ...] = ()
    """Priorities p_i used while training, one per objective (empty: all 1, as the paper)."""
    mu_scale: float = 0.01
    """Scale of the tie-breaking random vector mu in q_sigma."""
    init_modules: tuple[str, ...] = ()
    """OBJECTIVE=RUN_DIR: start that objective's module from another run's best checkpoint."""
    frozen: tuple[str, ...] = ()
    """Objectives (by short name) whose modules do not learn: they act as loaded."""
    seed_layout: Literal["auto", "vmap", "map"] = "auto"
    """How the seeds of one run share a program: 'vmap' batches them (wide kernels: GPUs);
    'map' runs them one after another in a `lax.map` (a seed then trains bit for bit as it
    would with any other number of seeds beside it); 'auto': map on CPU, where batched seeds
    cost more per seed (docs/performance.md), vmap elsewhere."""
    chunk_steps: int = 10_000
    """Environment steps per jitted chunk (progress, metrics, checkpoints and model selection in
    between: the reference checked its best model every 10,000 steps, the paper preset's value)."""
    keep_checkpoints: int = 3
    """Periodic checkpoints kept; the best params are kept for each of them (and one more)."""
    best_window: int = 100
    """Model selection: best mean total reward over this many recent episodes."""

    @property
    def learns_decision_values(self) -> bool:
        """Whether training this config trains the decision-value heads and scalings."""
        return bool(learns_decision_values(self.decision_values, self.decision_value_losses))

    def __post_init__(self) -> None:
        _require_int32(self, "train")
        finite = ("adam_eps", "discount", "epsilon_start", "epsilon_end")
        _require_finite(self, "train", finite + ("reward_coupling", "mu_scale"))
        for name in ("total_steps", "num_envs", "replay_size", "batch_size", "chunk_steps"):
            value = getattr(self, name)
            _require(value > 0, f"train.{name}", f"must be positive, got {value}")
        for name in ("target_update_period", "train_period", "keep_checkpoints", "best_window"):
            value = getattr(self, name)
            _require(value > 0, f"train.{name}", f"must be positive, got {value}")
        _require(
            self.learning_rate > 0 and math.isfinite(self.learning_rate),
            "train.learning_rate",
            f"must be positive, got {self.learning_rate}",
        )
        _require(
            self.batch_size <= self.replay_size,
            "train.batch_size",
            f"{self.batch_size} is larger than train.replay_size {self.replay_size}",
        )
        for name in ("epsilon_start", "epsilon_end"):
            value = getattr(self, name)
            _require(0.0 <= value <= 1.0, f"train.{name}", f"must be in [0, 1], got {value}")
        _require(
            0.0 <= self.discount <= 1.0, "train.discount", f"must be in [0, 1], got {self.discount}"
        )
        _require(self.adam_eps > 0, "train.adam_eps", f"must be positive, got {self.adam_eps}")
        _require(self.learning_starts >= 0, "train.learning_starts", "must be non-negative")
        _require(self.epsilon_decay_steps > 0, "train.epsilon_decay_steps", "must be positive")
        _require(  # NaN fails this too
            self.max_grad_norm >= 0,
            "train.max_grad_norm",
            f"must be non-negative (0 or inf: no clip), got {self.max_grad_norm}",
        )
        _require(
            self.grad_clip in ("per_tensor", "global"),
            "train.grad_clip",
            f"must be per_tensor or global, got {self.grad_clip!r}",
        )
        _require(
            self.decision_value_losses in ("variant", "always"),
            "train.decision_value_losses",
            f"must be variant or always, got {self.decision_value_losses!r}",
        )
        _require(self.mu_scale >= 0, "train.mu_scale", "must be non-negative")
        _require(
            self.seed_layout in ("auto", "vmap", "map"),
            "train.seed_layout",
            f"must be auto, vmap or map, got {self.seed_layout!r}",
        )
        _require(
            self.exploration in ("per_objective", "epsilon_greedy"),
            "train.exploration",
            f"got {self.exploration!r}",
        )
        _require(
            self.train_period % self.num_envs == 0 or self.num_envs % self.train_period == 0,
            "train.num_envs",
            f"{self.num_envs} must divide or be a multiple of train_period {self.train_period}",
        )
        _require(
            self.chunk_steps % self.num_envs == 0,
            "train.chunk_steps",
            f"{self.chunk_steps} must be a multiple of train.num_envs {self.num_envs}",
        )
        _require(
            self.total_steps % self.chunk_steps == 0,
            "train.total_steps",
            f"{self.total_steps} must be a multiple of train.chunk_steps {self.chunk_steps}",
        )
        if self.priorities:
            object.__setattr__(
                self, "priorities", check_priorities(self.priorities, "train.priorities")
            )
        object.__setattr__(self, "priorities", tuple(self.priorities))
        object.__setattr__(self, "frozen", check_objectives(self.frozen, "train.frozen"))
        parse_module_sources(self.init_modules, "train.init_modules")
        object.__setattr__(self, "init_modules", tuple(self.init_modules))

    def priorities_for(self, objectives: tuple[str, ...]) -> tuple[float, ...]:
        """The training priorities of an environment with these objectives (all 1 if unset)."""
        if not self.priorities:
            return (1.0,) * len(objectives)
        return check_priorities(self.priorities, "train.priorities", objectives)


@dataclass(frozen=True)
class EvalConfig:
    """Evaluation protocol (section "Experiments")."""

    episodes: int = 100
    """Episodes per model and priority set."""
    seed: int = 12345
    """Evaluation key (in [0, 2**32)): episode i draws its layout from this key and i, for
    every run and set."""
    max_steps: int = 2000
    """Step limit of an evaluation episode."""

    def __post_init__(self) -> None:
        _require_int32(self, "eval", exempt=("seed",))  # a key's seed is a uint32
        _require(
            0 <= self.seed < SEED_LIMIT, "eval.seed", f"must lie in [0, 2**32), got {self.seed}"
        )
        _require(self.episodes > 0, "eval.episodes", f"must be positive, got {self.episodes}")
        _require(self.max_steps > 0, "eval.max_steps", f"must be positive, got {self.max_steps}")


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
            _require(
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
        _require(
            len(frozen) < len(objectives),
            "train.frozen",
            f"every module of {spec.id} is frozen ({', '.join(frozen)}): nothing would learn",
        )

    @staticmethod
    def paper() -> Config:
        """The paper's table plus the reference's choices: 1M steps, SAME padding, lr 1e-4."""
        return Config(preset="paper")

    @staticmethod
    def quick() -> Config:
        """Learns visibly on a 2-core CPU in about 15 minutes per seed (VALID padding, with a
        border of 1 so that the networks see the whole view, the agent's energy included).
        Evaluated over the paper's 100 episodes per model and priority set: over 20, the
        layouts' noise alone moved the random policy's recharging return by 7 points."""
        return Config(
            network=NetworkConfig(padding="VALID", border=1),
            train=TrainConfig(
                total_steps=100_000,
                learning_rate=2.5e-4,
                learning_starts=5_000,
                epsilon_decay_steps=40_000,
                target_update_period=1_000,
                chunk_steps=5_000,
            ),
            eval=EvalConfig(episodes=100, max_steps=1000),
            preset="quick",
        )

    @staticmethod
    def smoke() -> Config:
        """Seconds, for CI: tiny everything, end to end."""
        return Config(
            env=EnvConfig(max_steps=100),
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
    def preset_named(name: str) -> Config:
        presets = {"paper": Config.paper, "quick": Config.quick, "smoke": Config.smoke}
        if name not in presets:
            raise ConfigError(f"preset: unknown {name!r}, choose one of {sorted(presets)}")
        return presets[name]()

    def replace(self, **sections) -> Config:
        return dataclasses.replace(self, **sections)

    def to_dict(self) -> dict:
        return {"version": CONFIG_VERSION, **dataclasses.asdict(self)}

    def to_json(self) -> str:
        return json.dumps(self.to_dict(), indent=2)

    @staticmethod
    def from_dict(data: dict) -> Config:
        """The config of a `to_dict` dict (a run's config.json), of any format `migrate` reads."""
        try:
            data = migrate(data)
            train = dict(data["train"])
            for name in ("priorities", "init_modules", "frozen"):  # lists in JSON
                train[name] = tuple(train.get(name, ()))
            network = dict(data["network"])
            if "mlp" in network:
                network["mlp"] = tuple(network["mlp"])
            return Config(
                env=EnvConfig(**data["env"]),
                network=NetworkConfig(**network),
                train=TrainConfig(**train),
                eval=EvalConfig(**data["eval"]),
                preset=data.get("preset", "custom"),
            )
        except (KeyError, TypeError, AttributeError) as error:
            raise ConfigError(f"config: malformed config data ({error})") from error


CONFIG_VERSION = 2
"""The format of `Config.to_dict` (a run's config.json); `migrate` reads the older one."""


def migrate(data: dict) -> dict:
    """A config dict of an older format in the current one. Format 1 (no "version") predates
    four fields, whose behaviour then is kept: gradients clipped by their global norm,
    MODQN's decision values learned, seeds vmapped; and its eval seed could be a negative
    int32, whose key is that of the uint32 2**32 + seed."""
    data = {k: dict(v) if isinstance(v, dict) else v for k, v in data.items()}
    version = data.pop("version", 1)
    if version == CONFIG_VERSION:
        return data
    if version != 1:
        raise ConfigError(f"config: format version {version!r} is not one modqn reads (1, 2)")
    train = data.get("train", {})
    train.setdefault("grad_clip", "global")
    train.setdefault("decision_value_losses", "always")
    train.setdefault("seed_layout", "vmap")
    seed = data.get("eval", {}).get("seed")
    if isinstance(seed, int) and -(2**31) <= seed < 0:
        data["eval"]["seed"] = seed % SEED_LIMIT
    return data
