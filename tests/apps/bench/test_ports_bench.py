"""`modqn bench ports`' rollout counts what it says, and it names the ports it measures."""

import jax
import pytest

from modqn.apps.bench.ports_bench import loop_config, make_batched_rollout, ports_named
from modqn.config import EnvConfig
from modqn.envs import registry
from modqn.envs.ports import PORTS


@pytest.mark.parametrize(
    ("env_id", "max_steps", "ended"),
    # Mountain car cannot reach the flag in 12 steps: only the limit ends it (steps 5 and 10).
    [("deep-sea-treasure-jax-v0", 1, 4 * 12), ("mo-mountaincar-jax-v0", 5, 4 * 2)],
)
def test_every_copy_restarts_where_it_ended(env_id, max_steps, ended):
    bound = registry.make(EnvConfig(id=env_id, max_steps=max_steps))
    checksum, count = make_batched_rollout(bound, num_envs=4, steps=12)(jax.random.key(0))
    assert int(count) == ended
    assert float(checksum) != 0.0


def test_ports_are_named_by_their_mo_gymnasium_ids():
    assert ports_named() == PORTS
    assert [p.jax_id for p in ports_named(["mo-mountaincar-v0"])] == ["mo-mountaincar-jax-v0"]
    with pytest.raises(ValueError, match=r"no JAX port of \['minecart-rgb-v0'\]"):
        ports_named(["minecart-rgb-v0"])


def test_both_loops_run_modqn_dv_learning_from_the_first_step():
    config = loop_config("deep-sea-treasure-v0", 300)
    assert config.env.id == "deep-sea-treasure-v0"
    assert config.train.decision_values
    assert (config.train.learning_starts, config.train.chunk_steps) == (0, 300)
