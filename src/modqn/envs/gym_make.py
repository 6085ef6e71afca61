"""Gymnasium / MO-Gymnasium environments by id, as modqn makes them: observations flattened to a
vector where they are not a Box, Gymnasium's known-benign warnings for MO envs dropped, and a
missing optional dependency named with the command that installs it."""

from __future__ import annotations

import contextlib
import re
import warnings
from importlib.metadata import PackageNotFoundError, requires

import gymnasium
import mo_gymnasium  # noqa: F401  (registers its ids)
from gymnasium import spaces

from modqn.envs.protocol import EnvSpecError

FLATTEN = "gymnasium.wrappers.FlattenObservation"
"""The wrapper that flattens Dict, Tuple, Discrete, MultiDiscrete and MultiBinary observations
into one vector (Discrete entries one-hot), as the learner reads them."""

BENIGN_WARNINGS = (
    # Box spaces declared with float64 bounds and a float32 dtype: the bounds are cast.
    r"Box (low|high)'s precision lowered by casting to",
    # The passive checker expects a scalar reward; an MO env's is a vector by design.
    r"The reward returned by `step\(\)` must be a float",
    # Dict observations of Python ints for their Discrete entries (breakable-bottles-v0):
    # FlattenObservation reads them as the space's values.
    r"The obs returned by the `(reset|step)\(\)` method was expecting a numpy array",
)
"""Gymnasium's warnings that say nothing to a modqn user about an MO-Gymnasium env (modqn
checks the spaces itself, `spec_from_gym`): dropped while modqn makes the env and during the
first reset and step, the calls the passive checker checks. Every other warning shows."""


@contextlib.contextmanager
def benign_warnings_dropped():
    """`BENIGN_WARNINGS` ignored inside the block (Gymnasium's colour codes before them)."""
    with warnings.catch_warnings():
        for pattern in BENIGN_WARNINGS:
            warnings.filterwarnings("ignore", message=r"(\x1b\[[\d;]*m)?(WARN: )?" + pattern)
        yield


def _flattened(space: gymnasium.Space) -> bool:
    kinds = (spaces.Dict, spaces.Tuple, spaces.Discrete, spaces.MultiDiscrete, spaces.MultiBinary)
    return isinstance(space, kinds)


def observation_wrapper(env: gymnasium.Env) -> str | None:
    """The wrapper `make_gym_env` put around `env`'s observations (`FLATTEN`), or None."""
    while isinstance(env, gymnasium.Wrapper):
        if isinstance(env, gymnasium.wrappers.FlattenObservation):
            return FLATTEN
        env = env.env
    return None


def make_gym_env(env_id: str, max_steps: int | None = None) -> gymnasium.Env:
    """One Gymnasium / MO-Gymnasium environment by id (MO-Gymnasium's ids are registered on
    import), with `max_steps` as its time limit when given, and observations that are not a Box
    flattened (`FLATTEN`); an unknown id, or one whose optional dependency is missing, is
    named."""
    kwargs = {} if max_steps is None else {"max_episode_steps": max_steps}
    try:
        with benign_warnings_dropped():
            env = gymnasium.make(env_id, **kwargs)
    except gymnasium.error.Error as error:
        raise EnvSpecError(f"env.id: cannot make {env_id!r} ({error})") from error
    except ModuleNotFoundError as error:
        raise EnvSpecError(f"env.id: cannot make {env_id!r} ({missing(error)})") from error
    if _flattened(env.observation_space):
        try:
            env = gymnasium.wrappers.FlattenObservation(env)
        except (NotImplementedError, TypeError, ValueError) as error:
            env.close()
            raise EnvSpecError(
                f"environment {env_id!r}: its observations {env.observation_space} cannot be "
                f"flattened ({error})"
            ) from error
    return QuietFirstCalls(env)


def missing(error: ModuleNotFoundError) -> str:
    """What to install for the module an environment could not import, as Gymnasium says it
    for Box2D: MO-Gymnasium's extra where one of its optional dependencies provides it (the
    package named as the module's, `highway_env` as highway-env), else the module's name."""
    if not error.name:
        return str(error)
    module = error.name.split(".")[0]
    package = re.sub(r"[-_.]+", "-", module).lower()
    extra = _mo_gymnasium_extras().get(package)
    if extra is None:
        return f"the module {module!r} is not installed: install the package that provides it"
    return (
        f'{package} is not installed, you can install it with `pip install "mo-gymnasium[{extra}]"`'
    )


def _mo_gymnasium_extras() -> dict[str, str]:
    """{normalised package name: the MO-Gymnasium extra that requires it} (the first one)."""
    try:
        requirements = requires("mo-gymnasium") or []
    except PackageNotFoundError:
        return {}
    extras: dict[str, str] = {}
    for requirement in requirements:
        name = re.match(r"[A-Za-z0-9._-]+", requirement)
        extra = re.search(r"""extra\s*==\s*["']([^"']+)["']""", requirement)
        if name and extra and extra.group(1) not in ("all", "testing"):
            extras.setdefault(re.sub(r"[-_.]+", "-", name.group()).lower(), extra.group(1))
    return extras


class QuietFirstCalls(gymnasium.Wrapper):
    """An env whose first reset and first step (the calls Gymnasium's passive checker checks)
    drop `BENIGN_WARNINGS`; later calls go straight through."""

    def __init__(self, env: gymnasium.Env):
        super().__init__(env)
        self._checked: set[str] = set()

    def _first(self, name: str, call, *args, **kwargs):
        if name in self._checked:
            return call(*args, **kwargs)
        with benign_warnings_dropped():
            out = call(*args, **kwargs)
        self._checked.add(name)
        return out

    def reset(self, **kwargs):
        return self._first("reset", self.env.reset, **kwargs)

    def step(self, action):
        return self._first("step", self.env.step, action)
