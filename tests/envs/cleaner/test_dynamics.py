"""Dynamics on hand-built layouts: motion, sliding, contacts, energy, rewards, episode end."""

import math

import jax
import jax.numpy as jnp
import numpy as np
from hypothesis import given, settings
from hypothesis import strategies as st

from modqn.envs.cleaner import EnvParams, make_state, reset_state, transition
from modqn.envs.cleaner.constants import NUM_DIRT, REST_DISTANCE
from modqn.envs.cleaner.dynamics import rect_distance
from modqn.envs.cleaner.layout import inside_any

PARAMS = EnvParams()
FAR_DIRT = np.full((NUM_DIRT, 2), -6.5)
WALL_X = 7.5
# Jitted: one compile each, where eager calls would compile every operation on its own.
_step = jax.jit(transition)
_reset = jax.jit(reset_state)
_distances = jax.jit(jax.vmap(rect_distance, in_axes=(0, None)))
_inside = jax.jit(jax.vmap(inside_any, in_axes=(0, None, None)))
_choice = jax.jit(lambda key, p: jax.random.choice(key, 3, (200,), p=p))
_split3 = jax.jit(lambda seed: jax.random.split(jax.random.key(seed), 3))


def _rollout_fn(num_steps):
    def rollout(key, state, actions, params):
        def body(state, inputs):
            key, action = inputs
            state, facts = transition(key, state, action, params)
            return state, (state, facts)

        return jax.lax.scan(body, state, (jax.random.split(key, num_steps), actions))

    return jax.jit(rollout)


_rollout_1000 = _rollout_fn(1000)
_rollout_200 = _rollout_fn(200)


def _run(state, actions, params=PARAMS, seed=0):
    facts = []
    for i, action in enumerate(actions):
        state, fact = _step(jax.random.key(seed + i), state, jnp.int32(action), params)
        facts.append(fact)
    return state, facts


def _open(pos, angle=0.0, obstacles=(), chargers=(), energy=1.0, dirt=FAR_DIRT, time=0):
    return make_state(list(obstacles), list(chargers), dirt, pos, angle, energy, time)


def test_straight_motion_is_exactly_one_tenth_per_step():
    state = _open([-3.0, 1.0])
    for k in range(1, 11):
        state, _ = _run(state, [1])
        np.testing.assert_allclose(state.agent_pos, [-3.0 + 0.1 * k, 1.0], atol=1e-6)
    assert float(state.agent_angle) == 0.0


def test_turn_direction_of_each_action():
    for action, turn in ((0, -0.25), (1, 0.0), (2, 0.25)):
        state, _ = _run(_open([0.0, 0.0]), [action])
        np.testing.assert_allclose(state.agent_angle, turn, atol=1e-7)
        np.testing.assert_allclose(
            state.agent_pos, [0.1 * math.cos(turn), 0.1 * math.sin(turn)], atol=1e-6
        )
    # Action 0 is a right turn on the y-up map: facing +x, the agent drifts to -y.
    state, _ = _run(_open([0.0, 0.0]), [0])
    assert float(state.agent_pos[1]) < 0


def test_angle_is_wrapped_and_keeps_precision():
    state, _ = _run(_open([0.0, 0.0], angle=math.pi - 0.1), [2])
    np.testing.assert_allclose(state.agent_angle, -math.pi + 0.15, atol=1e-6)
    state, _ = _run(_open([0.0, 0.0]), [2] * 400)
    expected = math.remainder(400 * 0.25, 2 * math.pi)
    np.testing.assert_allclose(state.agent_angle, expected, atol=1e-4)


def test_head_on_stops_exactly_at_rest_distance():
    state = _open([WALL_X - 0.7, 0.3])
    xs = []
    for _ in range(4):
        state, facts = _run(state, [1])
        xs.append(float(state.agent_pos[0]))
    np.testing.assert_allclose(xs, [6.9, WALL_X - REST_DISTANCE, 6.995, 6.995], atol=1e-5)
    np.testing.assert_allclose(state.agent_pos[1], 0.3, atol=1e-6)


def test_head_on_against_an_obstacle_face():
    state, _ = _run(_open([-2.0, 0.3], obstacles=[[0, 0, 1, 1]]), [1] * 8)
    np.testing.assert_allclose(state.agent_pos, [-1.0 - REST_DISTANCE, 0.3], atol=1e-5)


def test_sliding_along_a_wall_at_an_angle_has_coulomb_friction():
    angle = math.pi / 4
    state = _open([WALL_X - REST_DISTANCE, 0.0], angle=angle)
    state, facts = _run(state, [1])
    v_n = v_t = 0.1 * math.cos(angle)
    np.testing.assert_allclose(state.agent_pos, [6.995, v_t - 0.2 * v_n], atol=1e-5)
    assert float(facts[0].reward[0]) == -1.0
    # Reaching the wall mid-step: only the removed part of v_n brakes the slide.
    state = _open([WALL_X - 0.55, 0.0], angle=angle)
    state, _ = _run(state, [1])
    removed = v_n - 0.045
    np.testing.assert_allclose(state.agent_pos, [6.995, v_t - 0.2 * removed], atol=1e-5)


def test_steep_angle_stops_when_friction_exceeds_the_slide():
    angle = 0.1  # v_t = 0.00998 < 0.2 * v_n = 0.0199: the slide stops
    state, _ = _run(_open([WALL_X - REST_DISTANCE, 1.0], angle=angle), [1])
    np.testing.assert_allclose(state.agent_pos, [6.995, 1.0], atol=1e-5)


def test_into_a_floor_corner_it_stops():
    corner = WALL_X - REST_DISTANCE
    state, _ = _run(_open([corner - 0.3, corner - 0.3], angle=math.pi / 4), [1] * 10)
    np.testing.assert_allclose(state.agent_pos, [corner, corner], atol=1e-5)


def _min_gap(state):
    distance, _ = rect_distance(state.agent_pos, state.solids)
    return float(jnp.min(jnp.where(state.solid_mask, distance, jnp.inf)))


def test_never_overlaps_a_convex_corner_or_overlapping_obstacles():
    obstacles = [[0, 0, 1, 1], [2, 1, 1, 2], [-1, 3, 2, 1]]
    for angle in np.linspace(-math.pi, math.pi, 24, endpoint=False):
        start = 3.0 * np.array([math.cos(angle), math.sin(angle)]) + np.array([0.5, 1.0])
        heading = angle + math.pi
        state = _open(start, angle=heading, obstacles=obstacles)
        if bool(inside_any(state.agent_pos[None], state.solids, state.solid_mask)[0]):
            continue
        for i in range(40):
            state, _ = _run(state, [1 if i % 7 else 2], seed=i)
            if i > 0:
                assert _min_gap(state) >= 0.5 - 1e-4


def test_start_within_reach_of_an_obstacle_is_pushed_out_on_the_first_step():
    state = _open([1.2, 0.0], angle=math.pi / 2, obstacles=[[0, 0, 1, 1]])
    assert _min_gap(state) < 0.5
    state, _ = _run(state, [1])
    assert _min_gap(state) >= 0.5 - 1e-5


def test_a_batch_mixing_open_floor_walls_and_overlaps_moves_each_as_alone():
    # The clip and projection stages are skipped where they change nothing; under vmap they
    # run for the batch when any environment needs them. Each must still move as alone.
    corner = WALL_X - REST_DISTANCE
    states = [
        _open([0.0, 0.0]),  # open floor: both stages skipped
        _open([corner - 0.05, 0.0], angle=0.3),  # slides along the wall: clipped
        _open([1.2, 0.0], angle=math.pi / 2, obstacles=[[0, 0, 1, 1]]),  # overlaps: projected
        _open([corner - 0.3, corner - 0.3], angle=math.pi / 4),  # into a corner
    ]
    alone = [_step(jax.random.key(3), s, jnp.int32(1), PARAMS)[0].agent_pos for s in states]
    batch = jax.tree.map(lambda *leaves: jnp.stack(leaves), *states)
    keys = jnp.stack([jax.random.key(3)] * len(states))
    step_batch = jax.jit(jax.vmap(transition, in_axes=(0, 0, None, None)))
    together = step_batch(keys, batch, jnp.int32(1), PARAMS)[0].agent_pos
    np.testing.assert_array_equal(np.asarray(together), np.stack(alone))
    # A batch where no environment needs either stage (both are skipped) is still exact; of
    # the same size, it runs the same program.
    open_floor = jax.tree.map(lambda leaf: jnp.stack([leaf[0]] * len(states)), batch)
    moved = step_batch(keys, open_floor, jnp.int32(1), PARAMS)[0].agent_pos
    np.testing.assert_array_equal(np.asarray(moved), np.stack([alone[0]] * len(states)))


def test_collision_penalty_while_touching_and_not_one_step_late():
    state = _open([WALL_X - 0.7, 0.0])
    state, facts = _run(state, [1, 1, 1])
    assert [float(f.reward[0]) for f in facts] == [0.0, -1.0, -1.0]
    state = _open([WALL_X - REST_DISTANCE, 0.0], angle=math.pi)
    state, facts = _run(state, [1])
    assert float(facts[0].reward[0]) == 0.0


def test_dirt_collected_on_the_step_of_contact_and_respawned_free():
    dirt = FAR_DIRT.copy()
    dirt[3] = [0.85, 0.0]  # 0.85 away before the move, 0.75 after it
    dirt[5] = [0.1, 0.79]
    obstacles = [[0, -4, 4, 2]]
    state = _open([0.0, 0.0], dirt=dirt, obstacles=obstacles)
    next_state, facts = _run(state, [1])
    assert float(facts[0].reward[1]) == 2.0
    collected = np.asarray(facts[0].collected)
    assert collected[[3, 5]].all() and collected.sum() == 2
    new = np.asarray(next_state.dirt)
    keep = np.ones(NUM_DIRT, bool)
    keep[[3, 5]] = False
    np.testing.assert_array_equal(new[keep], dirt[keep])
    assert not np.allclose(new[3], dirt[3]) and not np.allclose(new[3], new[5])
    assert not np.any(inside_any(next_state.dirt, next_state.solids, next_state.solid_mask))
    assert np.all(np.abs(new) <= 7.0)


def test_dirt_just_out_of_reach_is_not_collected():
    dirt = FAR_DIRT.copy()
    dirt[0] = [0.1, 0.81]
    _, facts = _run(_open([0.0, 0.0], dirt=dirt), [1])
    assert float(facts[0].reward[1]) == 0.0


def test_charging_settles_at_0_99_and_rewards_the_charge():
    state = _open([WALL_X - REST_DISTANCE, 0.0], chargers=[[6, 0, 1, 1]], energy=0.5)
    state, facts = _run(state, [1])
    np.testing.assert_allclose(facts[0].reward, [-1.0, 0.0, 0.05], atol=1e-6)
    np.testing.assert_allclose(state.energy, 0.5 + 0.05 - 0.001, atol=1e-6)
    state, (_, facts) = _rollout_200(jax.random.key(0), state, jnp.ones(200, jnp.int32), PARAMS)
    np.testing.assert_allclose(state.energy, 0.99, atol=1e-5)
    np.testing.assert_allclose(facts.reward[-1, 2], 0.001, atol=1e-5)


def test_a_lower_start_energy_still_charges_up_to_1():
    # docs/cleaner.md: E "never exceeds 1.0" and a charger gives (1 - E) * 0.1; an episode
    # started at 0.5 charges as one that fell to 0.5 does.
    params = PARAMS.replace(energy_start=0.5)
    state = _open([WALL_X - REST_DISTANCE, 0.0], chargers=[[6, 0, 1, 1]], energy=0.9)
    state, facts = _run(state, [1, 1], params)
    np.testing.assert_allclose(facts[0].reward[2], 0.01, atol=1e-6)
    np.testing.assert_allclose(
        state.energy, 0.9 + 0.01 - 0.001 + (1 - 0.909) * 0.1 - 0.001, atol=1e-6
    )
    assert float(state.energy) > 0.9


def test_low_energy_penalty_takes_precedence_over_the_charge():
    # E = 0.001 on a charger: E' = 0.001 + 0.0999 - 0.001 = 0.0999 <= 0.1, so rg = -1, not the
    # 0.0999 charged; the next step ends above 0.1 and rewards its charge again.
    state = _open([WALL_X - REST_DISTANCE, 0.0], chargers=[[6, 0, 1, 1]], energy=0.001)
    state, facts = _run(state, [1, 1])
    assert float(facts[0].reward[2]) == -1.0 and not bool(facts[0].terminated)
    np.testing.assert_allclose(facts[1].reward[2], (1 - 0.0999) * 0.1, atol=1e-6)
    np.testing.assert_allclose(state.energy, 0.0999 + (1 - 0.0999) * 0.1 - 0.001, atol=1e-6)


def test_charger_contact_uses_the_skin_distance():
    # Moving along the charger's left face (x = -1.5): 0.505 from it is a contact (<= 0.51, but
    # beyond the radius 0.5, so only the skin makes it one), 0.515 is not.
    for gap, rg in ((0.505, (1 - 0.5) * 0.1), (0.515, 0.0)):
        state = _open([-1.5 - gap, 0.0], angle=math.pi / 2, chargers=[[0, 0, 1.5, 1]], energy=0.5)
        _, facts = _run(state, [1])
        np.testing.assert_allclose(facts[0].reward[2], rg, atol=1e-6)


def test_wall_contact_uses_the_skin_distance_and_never_turns_the_agent():
    # Moving along the right wall: 0.507 from its face is a contact (<= 0.51), 0.52 is not.
    for gap, ca in ((0.507, -1.0), (0.52, 0.0)):
        state, facts = _run(_open([WALL_X - gap, 0.0], angle=math.pi / 2), [1])
        assert float(facts[0].reward[0]) == ca
        np.testing.assert_allclose(state.agent_pos, [WALL_X - gap, 0.1], atol=1e-6)
        assert float(state.agent_angle) == np.float32(math.pi / 2)
    # Into the wall at 45 degrees: it slides and stops against it, its heading unchanged.
    state = _open([WALL_X - 0.6, 0.0], angle=math.pi / 4)
    state, facts = _run(state, [1, 1, 1])
    assert [float(f.reward[0]) for f in facts][-1] == -1.0
    assert float(state.agent_angle) == np.float32(math.pi / 4)


def test_low_energy_penalty_from_step_900_and_termination_at_step_1000():
    state = _open([WALL_X - REST_DISTANCE, 0.0])  # pushes against the wall: no charger
    _, (states, facts) = _rollout_1000(jax.random.key(0), state, jnp.ones(1000, jnp.int32), PARAMS)
    rg = np.asarray(facts.reward[:, 2])
    penalised = np.nonzero(rg == -1.0)[0] + 1  # step numbers
    assert penalised[0] == 900 and len(penalised) == 101
    np.testing.assert_array_equal(rg[:899], 0.0)
    terminated = np.nonzero(np.asarray(facts.terminated))[0] + 1
    np.testing.assert_array_equal(terminated, [1000])
    assert float(states.energy[-1]) == 0.0
    assert np.all(np.diff(np.asarray(states.energy)) < 0)


def test_truncation_at_max_steps():
    state = _open([0.0, 0.0], time=1998)
    state, facts = _run(state, [1, 1])
    assert [bool(f.truncated) for f in facts] == [False, True]
    assert int(state.time) == 2000
    state, facts = _run(_open([0.0, 0.0]), [1] * 5, params=EnvParams(max_steps=5))
    assert [bool(f.truncated) for f in facts] == [False] * 4 + [True]
    assert not any(bool(f.terminated) for f in facts)


def _check_invariants(states, facts, start):
    energy = np.asarray(states.energy)
    assert np.all((energy >= 0) & (energy <= 1))
    reward = np.asarray(facts.reward)
    assert set(np.unique(reward[:, 0])) <= {-1.0, 0.0}
    assert np.all(reward[:, 1] >= 0) and np.all(reward[:, 1] == np.round(reward[:, 1]))
    assert np.all((reward[:, 2] >= -1) & (reward[:, 2] <= 0.1 + 1e-7))
    distance = _distances(states.agent_pos, start.solids)[0]
    gap = np.where(np.asarray(start.solid_mask), np.asarray(distance), np.inf).min(axis=1)
    assert gap.min() >= 0.5 - 1e-4
    assert np.all(np.abs(np.asarray(states.agent_pos)) <= 7.0 + 1e-4)
    assert not np.any(np.asarray(_inside(states.dirt, start.solids, start.solid_mask)))


@settings(max_examples=12, deadline=None)
@given(
    seed=st.integers(0, 2**31 - 1),
    crowded=st.booleans(),
    bias=st.sampled_from([0.2, 0.33, 0.6]),
)
def test_random_rollouts_keep_the_invariants(seed, crowded, bias):
    params = EnvParams(min_obstacles=5) if crowded else PARAMS
    key_layout, key_actions, key_steps = _split3(seed)
    start = _reset(key_layout, params)
    probabilities = (
        jnp.array([bias, 1.0 - 2 * bias, bias]) if bias < 0.5 else jnp.array([0.1, 0.8, 0.1])
    )
    actions = _choice(key_actions, probabilities)
    _, (states, facts) = _rollout_200(key_steps, start, actions, params)
    _check_invariants(states, facts, start)
