"""The vector adapter against the sync vector envs of single CleanerEnvs, bit for bit."""

import gymnasium as gym
import mo_gymnasium as mo_gym
import numpy as np
import pytest
from gymnasium.vector import AutoresetMode
from mo_gymnasium.wrappers.vector import MOSyncVectorEnv

import modqn  # noqa: F401  (registers the envs)
from modqn.envs.cleaner.gym_env import InvalidActionError
from modqn.envs.cleaner.gym_vector import CleanerScalarVectorEnv, CleanerVectorEnv

B = 3
EPISODE = 6  # short episodes, so that every mode resets several times
STEPS = 20


def _same(a, b, where: str) -> None:
    """Equal values, shapes and dtypes, recursing into info dicts and object arrays."""
    if isinstance(a, dict):
        assert isinstance(b, dict) and a.keys() == b.keys(), f"{where}: {a.keys()} {b.keys()}"
        for k in a:
            _same(a[k], b[k], f"{where}[{k!r}]")
        return
    if isinstance(a, tuple):
        assert isinstance(b, tuple) and len(a) == len(b), where
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            _same(x, y, f"{where}[{i}]")
        return
    a, b = np.asarray(a), np.asarray(b)
    assert (a.dtype, a.shape) == (b.dtype, b.shape), where
    if a.dtype == object:
        for i, (x, y) in enumerate(zip(a, b, strict=True)):
            assert (x is None) == (y is None), f"{where}[{i}]"
            if x is not None:
                _same(x, y, f"{where}[{i}]")
    else:
        np.testing.assert_array_equal(a, b, err_msg=where)


def _play_both(ours, theirs, *, partial_reset_at: int | None = 8) -> int:
    """Step both with the same random actions; compare every output; return episodes ended."""
    _same(ours.reset(seed=11), theirs.reset(seed=11), "reset")
    rng = np.random.default_rng(0)
    ended = 0
    for t in range(STEPS):
        if t == partial_reset_at:  # copy 1 alone starts anew: the copies' episodes interleave
            mask = np.array([False, True, False])
            _same(
                ours.reset(options={"reset_mask": mask.copy()}),
                theirs.reset(options={"reset_mask": mask.copy()}),
                f"reset_mask at {t}",
            )
        actions = rng.integers(0, 3, B)
        a, b = ours.step(actions), theirs.step(actions)
        _same(a, b, f"step {t}")
        for returned in (a[0], a[1], a[4]["energy"]):  # the caller's to write: no aliasing
            returned[...] = 0
        ended += int(np.sum(a[2] | a[3]))
        if ours.autoreset_mode == AutoresetMode.DISABLED and (a[2] | a[3]).any():
            mask = a[2] | a[3]
            _same(
                ours.reset(options={"reset_mask": mask.copy()}),
                theirs.reset(options={"reset_mask": mask.copy()}),
                f"reset of the ended copies at {t}",
            )
    return ended


def test_make_vec_builds_the_vector_env_and_matches_mo_gymnasiums_sync_env():
    ours = gym.make_vec("cleaner-v0", num_envs=B, max_episode_steps=EPISODE)
    assert isinstance(ours.unwrapped, CleanerVectorEnv)
    assert ours.metadata["autoreset_mode"] == AutoresetMode.NEXT_STEP
    assert ours.observation_space == gym.vector.utils.batch_space(ours.single_observation_space, B)
    assert ours.action_space == gym.spaces.MultiDiscrete([3] * B)
    theirs = MOSyncVectorEnv(
        [lambda: mo_gym.make("cleaner-v0", max_episode_steps=EPISODE) for _ in range(B)]
    )
    assert ours.reward_space == theirs.reward_space
    # No masked reset here: MOSyncVectorEnv's step does not update the observations that
    # SyncVectorEnv's masked reset returns for the other copies (their first ones come back).
    # The masked resets are compared with Gymnasium's own SyncVectorEnv below.
    assert _play_both(ours, theirs, partial_reset_at=None) >= 2 * B


@pytest.mark.parametrize("mode", [AutoresetMode.SAME_STEP, AutoresetMode.DISABLED])
def test_every_autoreset_mode_matches_gymnasiums_sync_env(mode):
    """The scalar variant against Gymnasium's own SyncVectorEnv, which has every mode:
    SameStep's final observations and infos, Disabled's masked resets."""
    ours = gym.make_vec(
        "cleaner-sum-v0", num_envs=B, max_episode_steps=EPISODE, autoreset_mode=mode
    )
    assert isinstance(ours.unwrapped, CleanerScalarVectorEnv)
    theirs = gym.make_vec(
        "cleaner-sum-v0",
        num_envs=B,
        max_episode_steps=EPISODE,
        vectorization_mode="sync",
        vector_kwargs={"autoreset_mode": mode},
    )
    assert _play_both(ours, theirs) >= 2 * B


def test_next_step_with_a_masked_reset_matches_gymnasiums_sync_env():
    ours = gym.make_vec("cleaner-sum-v0", num_envs=B, max_episode_steps=EPISODE)
    theirs = gym.make_vec(
        "cleaner-sum-v0", num_envs=B, max_episode_steps=EPISODE, vectorization_mode="sync"
    )
    assert _play_both(ours, theirs) >= 2 * B


def test_seed_lists_and_masked_resets_with_seeds_match_gymnasiums_sync_env():
    """Each copy's generator as Env.reset keeps it: a seed replaces it, None keeps it, also
    after autoresets and masked resets have drawn from it."""
    ours = gym.make_vec("cleaner-sum-v0", num_envs=B, max_episode_steps=EPISODE)
    theirs = gym.make_vec(
        "cleaner-sum-v0", num_envs=B, max_episode_steps=EPISODE, vectorization_mode="sync"
    )
    _play_both(ours, theirs)  # several autoresets of every copy
    for seed, mask in (
        ([None, 7, None], None),
        (None, np.array([True, False, True])),
        ([3, None, None], np.array([True, True, False])),
        (None, None),
    ):
        options = None if mask is None else {"reset_mask": mask.copy()}
        theirs_options = None if mask is None else {"reset_mask": mask.copy()}
        _same(
            ours.reset(seed=seed, options=options),
            theirs.reset(seed=seed, options=theirs_options),
            f"reset {seed} {mask}",
        )
        for t in range(EPISODE + 1):
            actions = np.full(B, t % 3)
            _same(ours.step(actions), theirs.step(actions), f"after reset {seed} {mask}, step {t}")
    with pytest.raises(ValueError, match="environment 1"):
        ours.reset(seed=[5, -1, 7])  # refused before any copy's generator changes
    _same(ours.reset(), theirs.reset(), "reset after a refused seed list")


@pytest.mark.parametrize("mode", ["SameStep", "Disabled"])
def test_the_vector_rewards_are_the_scalar_variants_split_by_objective(mode):
    vector = CleanerVectorEnv(num_envs=B, max_steps=EPISODE, autoreset_mode=mode)
    scalar = CleanerScalarVectorEnv(num_envs=B, max_steps=EPISODE, autoreset_mode=mode)
    rng = np.random.default_rng(1)
    _same(vector.reset(seed=2), scalar.reset(seed=2), "reset")
    for t in range(2 * EPISODE + 2):
        actions = rng.integers(0, 3, B)
        obs, reward, terminated, truncated, infos = vector.step(actions)
        s_obs, s_reward, s_terminated, s_truncated, s_infos = scalar.step(actions)
        _same((obs, terminated, truncated), (s_obs, s_terminated, s_truncated), f"step {t}")
        assert reward.dtype == np.float32 and reward.shape == (B, 3)
        _same(reward.sum(axis=1, dtype=np.float32).astype(np.float64), s_reward, f"sum {t}")
        stepped = s_infos.get("_vector_reward", np.zeros(B, bool))
        np.testing.assert_array_equal(
            s_infos.get("vector_reward", reward)[stepped], reward[stepped]
        )
        if "final_info" in s_infos:
            assert mode == "SameStep" and "vector_reward" not in infos["final_info"]
            _same(infos["final_obs"], s_infos["final_obs"], f"final_obs {t}")
            ended = s_infos["_final_info"]
            np.testing.assert_array_equal(
                s_infos["final_info"]["vector_reward"][ended], reward[ended]
            )
        done = terminated | truncated
        if mode == "Disabled" and done.any():
            _same(
                vector.reset(options={"reset_mask": done.copy()}),
                scalar.reset(options={"reset_mask": done.copy()}),
                f"masked reset {t}",
            )


def test_same_seed_same_rollout_and_stepping_compiles_once():
    env = CleanerVectorEnv(num_envs=B, max_steps=EPISODE)
    runs = []
    for _ in range(2):
        obs, _ = env.reset(seed=5)
        frames = [obs]
        for t in range(2 * EPISODE + 1):  # through two resets
            frames.append(env.step(np.full(B, t % 3))[0])
        runs.append(np.stack(frames))
    np.testing.assert_array_equal(runs[0], runs[1])
    step = env._jitted.step
    assert step._cache_size() == 1
    for mode in AutoresetMode:  # same rules: the same programs, whatever the mode
        other = CleanerVectorEnv(num_envs=B, max_steps=EPISODE, autoreset_mode=mode)
        other.reset(seed=1)
        for _ in range(EPISODE + 1):
            other.step(np.zeros(B, int))
            if mode == AutoresetMode.DISABLED and other._autoreset.any():
                other.reset(options={"reset_mask": other._autoreset.copy()})
        assert other._jitted is env._jitted
    assert step._cache_size() == 1 and env._jitted.reset_where._cache_size() == 1
    assert not np.array_equal(other.reset(seed=6)[0], env.reset(seed=5)[0])


def test_rgb_array_renders_every_copy():
    env = CleanerVectorEnv(num_envs=B, render_mode="rgb_array", render_size=60, max_steps=EPISODE)
    env.reset(seed=0)
    frames = env.render()
    assert len(frames) == B and all(f.shape == (60, 120, 3) and f.dtype == np.uint8 for f in frames)
    assert not np.array_equal(frames[0], frames[1])  # two layouts
    unrendered = CleanerVectorEnv(num_envs=B, max_steps=EPISODE)
    unrendered.reset(seed=0)
    with pytest.warns(UserWarning, match="CleanerVectorEnv.render .* render_mode='rgb_array'"):
        assert unrendered.render() is None


def test_bad_input_is_refused_with_what_was_wrong():
    env = CleanerVectorEnv(num_envs=B, max_steps=EPISODE)
    with pytest.raises(gym.error.ResetNeeded, match="before reset"):
        env.step(np.zeros(B, int))
    env.reset(seed=0)
    with pytest.raises(InvalidActionError, match=r"shape \(3,\)"):
        env.step(np.zeros(B + 1, int))
    with pytest.raises(InvalidActionError, match=r"got \[3\] for environment\(s\) \[1\]"):
        env.step(np.array([0, 3, 1]))
    with pytest.raises(InvalidActionError, match="dtype float"):
        env.step(np.zeros(B))
    with pytest.raises(TypeError, match="numpy bool array"):
        env.reset(options={"reset_mask": [True, False, False]})
    with pytest.raises(ValueError, match="at least one"):
        env.reset(options={"reset_mask": np.zeros(B, bool)})
    with pytest.raises(ValueError, match="only 'reset_mask'"):
        env.reset(options={"state": None})
    with pytest.raises(ValueError, match="one per environment"):
        env.reset(seed=[1, 2])
    with pytest.raises(ValueError, match="autoreset_mode"):
        CleanerVectorEnv(num_envs=2, autoreset_mode="Sometimes")
    with pytest.raises(ValueError, match="num_envs"):
        CleanerVectorEnv(num_envs=0)
    with pytest.raises(TypeError, match="unknown Cleaner parameter"):
        CleanerVectorEnv(num_envs=2, chargers=3)
    with pytest.raises(ValueError, match="render_mode"):
        CleanerVectorEnv(num_envs=2, render_mode="human")
    disabled = CleanerVectorEnv(num_envs=B, max_steps=EPISODE, autoreset_mode="Disabled")
    disabled.reset(seed=0)
    for _ in range(EPISODE):
        disabled.step(np.ones(B, int))
    with pytest.raises(gym.error.ResetNeeded, match=r"environment\(s\) \[0, 1, 2\] ended"):
        disabled.step(np.ones(B, int))
