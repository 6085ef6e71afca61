"""The Cleaner environment in JAX (docs/cleaner.md): jittable, vmappable, gymnax-style."""

from modqn.envs.cleaner.cleaner import Cleaner
from modqn.envs.cleaner.dynamics import StepFacts, transition
from modqn.envs.cleaner.layout import make_state, reset_state
from modqn.envs.cleaner.observation import render_observation
from modqn.envs.cleaner.types import EnvParams, EnvState

__all__ = [
    "Cleaner",
    "EnvParams",
    "EnvState",
    "StepFacts",
    "make_state",
    "render_observation",
    "reset_state",
    "transition",
]
