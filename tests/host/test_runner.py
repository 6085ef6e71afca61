"""Run folders: resuming equals not interrupting, checkpoint damage, refusals, model selection."""

import dataclasses
import hashlib
import json
import re
import shutil
import warnings
from pathlib import Path

import jax
import jax.numpy as jnp
import numpy as np
import pytest

from modqn.agent.loop import make_train
from modqn.config import Config, ConfigError, EnvConfig, EvalConfig, NetworkConfig
from modqn.envs.cleaner.cleaner import CLEANER_SPEC
from modqn.host.checkpoint import RUN_FORMAT, RunError, RunWarning, load_run
from modqn.host.metrics import read_metrics, select_best
from modqn.host.runner import train_run

# The smoke preset with 2 seeds of the shared runs `full_run` and `part_run`
# (tests/host/conftest.py): the same compiled training program as the CLI and reproduction
# tests, compiled once per session (tests/conftest.py).
CONFIG = Config.smoke()


def _with_steps(total: int) -> Config:
    return CONFIG.replace(train=dataclasses.replace(CONFIG.train, total_steps=total))


def _leaves(tree):
    return [np.asarray(x) for x in jax.tree.leaves(tree)]


def _assert_same_params(a, b):
    for x, y in zip(_leaves(a), _leaves(b), strict=True):
        np.testing.assert_array_equal(x, y)


def _part_run(part_run: Path, tmp_path: Path) -> Path:
    """A copy of the 200-step run (tests/host/conftest.py), to change."""
    return Path(shutil.copytree(part_run, tmp_path / "part"))


def _checkpoint_steps(run):
    return sorted(int(p.name) for p in (run / "checkpoints").iterdir() if p.name.isdigit())


def test_run_folder_contents(full_run):
    for name in ("run.json", "config.json", "metrics.csv", "training_curve.png"):
        assert (full_run / name).exists(), name
    rows = read_metrics(full_run / "metrics.csv")
    assert rows and {r["seed"] for r in rows} == {"0", "1"}
    assert all(int(r["length"]) <= CONFIG.env.max_steps for r in rows)
    run = load_run(full_run, "last")
    assert run.seeds == (0, 1) and run.variant == "dv"
    assert all(leaf.shape[0] == 2 for leaf in _leaves(run.params))


@pytest.mark.parametrize("seed", [0, 1])
def test_a_seed_trains_the_same_beside_other_seeds(full_run, tmp_path, seed):
    if jax.default_backend() != "cpu":
        pytest.skip("train.seed_layout 'auto' maps the seeds on CPU only")
    alone = train_run(CONFIG, tmp_path / "alone", seeds=1, seed=seed, progress=False)
    rows = read_metrics(alone / "metrics.csv")
    assert rows and {r["seed"] for r in rows} == {str(seed)}
    assert rows == [r for r in read_metrics(full_run / "metrics.csv") if r["seed"] == str(seed)]
    two, one = load_run(full_run, "last"), load_run(alone, "last")
    assert one.seeds == (seed,)
    _assert_same_params(jax.tree.map(lambda x: x[seed : seed + 1], two.params), one.params)


def _chunk_starts(monkeypatch) -> list[int]:
    """The start step t0 of every training chunk that train_run runs from now on."""
    import modqn.host.runner as runner

    starts, compiled = [], runner.compiled_trainer

    def spied(config, members):
        init, run_chunk = compiled(config, members)

        def chunk(state, t0):
            starts.append(int(t0))
            return run_chunk(state, t0)

        return init, chunk

    monkeypatch.setattr(runner, "compiled_trainer", spied)
    return starts


def test_resume_gives_the_same_result_as_not_interrupting(
    full_run, part_run, tmp_path, monkeypatch
):
    part = _part_run(part_run, tmp_path)  # the first 200 steps of full_run's settings
    starts = _chunk_starts(monkeypatch)
    train_run(CONFIG, part, seeds=2, resume=True, progress=False)
    assert starts == [200, 300]  # only the chunks the interrupted run had not trained
    resumed, uninterrupted = load_run(part, "last"), load_run(full_run, "last")
    _assert_same_params(resumed.params, uninterrupted.params)
    assert read_metrics(part / "metrics.csv") == read_metrics(full_run / "metrics.csv")


def _damage(run, step):
    for f in (run / "checkpoints" / str(step) / "packed_state").rglob("*"):
        if f.is_file():
            f.write_bytes(b"garbage")


def test_damaged_checkpoint_falls_back_to_the_previous_one(full_run, tmp_path, monkeypatch):
    run = tmp_path / "damaged"
    shutil.copytree(full_run, run)
    steps = _checkpoint_steps(run)
    latest = steps[-1]
    assert latest == CONFIG.train.total_steps and len(steps) > 1
    _damage(run, latest)
    starts = _chunk_starts(monkeypatch)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        train_run(CONFIG, run, seeds=2, resume=True, progress=False)
    damaged = [str(w.message) for w in caught if "is damaged" in str(w.message)]
    assert len(damaged) == 1 and f"checkpoints/{latest}" in damaged[0]
    assert starts == [latest - CONFIG.train.chunk_steps]  # resumed from the previous one
    assert (run / "set_aside" / "checkpoints" / str(latest) / "packed_state").is_dir()  # kept aside
    assert read_metrics(run / "metrics.csv") == read_metrics(full_run / "metrics.csv")

    for step in _checkpoint_steps(run):
        _damage(run, step)
    before = {name: (run / name).read_text() for name in ("metrics.csv", "config.json")}
    longer = CONFIG.replace(
        train=dataclasses.replace(CONFIG.train, total_steps=2 * CONFIG.train.total_steps)
    )
    with (
        pytest.raises(RunError, match="every checkpoint is damaged"),
        pytest.warns(UserWarning, match="is damaged"),
    ):
        train_run(longer, run, seeds=2, resume=True, progress=False)
    assert {name: (run / name).read_text() for name in before} == before


def test_resume_after_a_stop_between_the_two_saves_of_a_step(full_run, tmp_path, monkeypatch):
    """The best params of a step are saved before its training state: a run stopped between
    the two resumes from the step before, and saves the half-saved step again."""
    run = tmp_path / "half_saved"
    shutil.copytree(full_run, run)
    latest = CONFIG.train.total_steps
    shutil.rmtree(run / "checkpoints" / str(latest))
    starts = _chunk_starts(monkeypatch)
    with pytest.warns(UserWarning, match=f"moved best/{latest} to"):
        train_run(CONFIG, run, seeds=2, resume=True, progress=False)
    assert starts == [latest - CONFIG.train.chunk_steps]
    assert read_metrics(run / "metrics.csv") == read_metrics(full_run / "metrics.csv")
    _assert_same_params(load_run(run, "best").params, load_run(full_run, "best").params)


def test_a_run_without_older_best_params_resumes_with_a_stand_in(full_run, tmp_path, monkeypatch):
    """Runs written before every best step was kept have only the newest one: falling back
    past a damaged checkpoint then takes that checkpoint's own params as the best, saying so."""
    run = tmp_path / "old_format"
    shutil.copytree(full_run, run)
    latest = CONFIG.train.total_steps
    for step in (run / "best").iterdir():
        if step.name.isdigit() and int(step.name) != latest:
            shutil.rmtree(step)
    _damage(run, latest)
    starts = _chunk_starts(monkeypatch)
    with pytest.warns(UserWarning) as said:
        train_run(CONFIG, run, seeds=2, resume=True, progress=False)
    messages = sorted(str(w.message) for w in said)
    patterns = (
        f"checkpoint .*checkpoints/{latest} is damaged \\(JSONDecodeError",
        f"params of checkpoint {latest - CONFIG.train.chunk_steps} stand in, and model "
        "selection starts again",
        f"resuming from step {latest - CONFIG.train.chunk_steps}: moved checkpoints/{latest}, "
        f"best/{latest} to .*set_aside$",
        f"resuming from step {latest - CONFIG.train.chunk_steps}: .*metrics.csv as it was .* "
        "is moved to .*set_aside/metrics.csv$",
    )
    assert len(messages) == len(patterns), messages
    for pattern in patterns:
        assert sum(bool(re.search(pattern, m)) for m in messages) == 1, (pattern, messages)
    assert starts == [latest - CONFIG.train.chunk_steps]
    assert read_metrics(run / "metrics.csv") == read_metrics(full_run / "metrics.csv")


def test_existing_folder_is_never_overwritten_without_a_flag(full_run):
    before = (full_run / "metrics.csv").read_text()
    with pytest.raises(ConfigError, match="already exists"):
        train_run(CONFIG, full_run, seeds=2, progress=False)
    changed = re.escape("different config: network.padding (the run: 'VALID', now: 'SAME')")
    with pytest.raises(ConfigError, match=changed):
        other = CONFIG.replace(network=NetworkConfig(padding="SAME", hidden=16))
        train_run(other, full_run, seeds=2, resume=True, progress=False)
    assert (full_run / "metrics.csv").read_text() == before


def test_a_run_is_never_shortened_and_a_file_is_not_a_run_folder(full_run, tmp_path):
    before = (full_run / "metrics.csv").read_text()
    with pytest.raises(
        ConfigError, match="total_steps 200 is below the 400 steps the run has done"
    ):
        train_run(_with_steps(200), full_run, seeds=2, resume=True, progress=False)
    assert (full_run / "metrics.csv").read_text() == before
    (tmp_path / "episode.mp4").write_text("not a run")
    for force in (False, True):
        with pytest.raises(ConfigError, match="episode.mp4 is a file, not a run folder"):
            train_run(CONFIG, tmp_path / "episode.mp4", force=force, progress=False)
    assert (tmp_path / "episode.mp4").read_text() == "not a run"
    with pytest.raises(ConfigError, match="out: cannot create the folder"):
        train_run(CONFIG, tmp_path / "episode.mp4" / "run", progress=False)
    never = CONFIG.replace(train=dataclasses.replace(CONFIG.train, learning_starts=400))
    with pytest.raises(ConfigError, match="learning_starts: 400 is not below train.total_steps"):
        train_run(never, tmp_path / "never", progress=False)
    assert not (tmp_path / "never").exists()


def test_a_diverged_training_stops_and_keeps_its_good_checkpoints(tmp_path, monkeypatch):
    import modqn.host.runner as runner

    compiled = runner.compiled_trainer

    def poisoned(config, members):  # seed 1's parameters become NaN in the third chunk
        init, run_chunk = compiled(config, members)

        def chunk(state, t0):
            state, metrics = run_chunk(state, t0)
            if int(t0) == 2 * CONFIG.train.chunk_steps:
                params = jax.tree.map(lambda x: x.at[1].set(jnp.nan), state.learner.params)
                state = state.replace(learner=state.learner.replace(params=params))
            return state, metrics

        return init, chunk

    monkeypatch.setattr(runner, "compiled_trainer", poisoned)
    run = tmp_path / "diverged"
    with pytest.raises(
        RunError, match=r"seed\(s\) \[1\] have non-finite parameters after step 300"
    ):
        train_run(CONFIG, run, seeds=2, progress=False)
    assert _checkpoint_steps(run) == [100, 200]  # nothing of the poisoned chunk was saved
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "diverged" and info["steps_done"] == 200
    assert all(np.isfinite(x).all() for x in _leaves(load_run(run, "last").params))


def test_force_refuses_a_folder_that_is_not_a_run(tmp_path):
    (tmp_path / "notes.txt").write_text("keep me")
    with pytest.raises(ConfigError, match="not a modqn run"):
        train_run(CONFIG, tmp_path, force=True, progress=False)
    assert (tmp_path / "notes.txt").exists()


def test_load_run_errors_name_the_folder(tmp_path):
    with pytest.raises(RunError, match="no such run folder"):
        load_run(tmp_path / "missing")
    with pytest.raises(RunError, match="not a modqn run folder"):
        load_run(tmp_path)
    for seeds in ("missing", [], ["0"], [True], 2):
        info = {"format": RUN_FORMAT} | ({} if seeds == "missing" else {"seeds": seeds})
        (tmp_path / "run.json").write_text(json.dumps(info))
        with pytest.raises(RunError, match=r"run\.json: 'seeds' must be a non-empty list"):
            load_run(tmp_path)
    train_run(_with_steps(200), tmp_path, seeds=2, force=True, progress=False)  # replaced
    assert load_run(tmp_path, "last").seeds == (0, 1)


def test_select_best():
    take, scores = select_best([[1.0], [3.0, 5.0], [0.0, 0.0]], [-np.inf, 3.0, 1.0], window=2)
    assert take.tolist() == [True, True, False]
    assert scores == [-np.inf, 4.0, 1.0]


def _lowered_chunk(config: Config) -> str:
    trainer = make_train(config)
    state = jax.eval_shape(trainer.init, jax.random.key(0), True, jnp.ones(3))
    return jax.jit(trainer.run_chunk).lower(state, jnp.int32(0)).as_text()


def test_the_shared_program_ignores_exactly_the_fields_it_drops():
    # compiled_trainer shares one program across these fields: the program must not read them.
    host_only = CONFIG.replace(
        train=dataclasses.replace(
            CONFIG.train,
            total_steps=3 * CONFIG.train.chunk_steps,
            keep_checkpoints=5,
            best_window=7,
            decision_values=False,
            priorities=(0.2, 0.3, 0.5),
        ),
        eval=EvalConfig(episodes=3, seed=1, max_steps=10),
        preset="custom",
    )
    program = _lowered_chunk(CONFIG)
    assert _lowered_chunk(host_only) == program
    read = CONFIG.replace(train=dataclasses.replace(CONFIG.train, learning_rate=1e-3))
    assert _lowered_chunk(read) != program


def test_fresh_and_resumed_runs_share_one_compiled_chunk(full_run, tmp_path):
    from modqn.host.runner import compiled_trainer

    _, run_chunk = compiled_trainer(CONFIG, 2)
    compiled = run_chunk._cache_size()  # full_run's 2 seeds (and other tests' seed counts)
    assert compiled >= 1
    part = train_run(_with_steps(200), tmp_path / "part", seeds=2, progress=False)
    train_run(CONFIG, part, seeds=2, resume=True, progress=False)
    assert run_chunk._cache_size() == compiled  # the part and its resumption compile nothing


def test_the_variant_and_the_priorities_reach_the_training_state():
    from modqn.agent.loop import seed_keys
    from modqn.host.runner import compiled_trainer

    for use_dv, priorities in ((True, (1.0, 1.0, 1.0)), (False, (0.2, 0.3, 0.5))):
        train = dataclasses.replace(CONFIG.train, decision_values=use_dv, priorities=priorities)
        init, _ = compiled_trainer(CONFIG.replace(train=train), 2)
        state = init(seed_keys(0, 2))  # the keys a run starts from: its compiled init
        np.testing.assert_array_equal(state.use_decision_values, [use_dv, use_dv])
        np.testing.assert_allclose(state.priorities, [priorities, priorities], rtol=1e-6)


def test_a_running_training_redraws_its_curve(tmp_path, monkeypatch):
    import modqn.host.runner as runner

    drawn = []
    monkeypatch.setattr(runner, "_plot_curve", lambda out, path: drawn.append(path))
    monkeypatch.setattr(runner, "PLOT_EVERY_S", -1.0)  # after every chunk
    train_run(_with_steps(200), tmp_path / "live", seeds=2, progress=False)
    assert len(drawn) == 200 // CONFIG.train.chunk_steps  # each chunk; the last is the end's
    drawn.clear()
    monkeypatch.setattr(runner, "PLOT_EVERY_S", 1e9)  # never during the run
    train_run(_with_steps(200), tmp_path / "short", seeds=2, progress=False)
    assert len(drawn) == 1  # at the end
    drawn.clear()
    train_run(_with_steps(200), tmp_path / "short", seeds=2, resume=True, progress=False)
    assert len(drawn) == 1  # a finished run resumed: nothing trained, the curve drawn again


def _adding_rg(full_run: Path, total: int = CONFIG.train.total_steps) -> Config:
    """Start ca and fc from `full_run` and freeze them: only the rg module learns."""
    train = dataclasses.replace(
        CONFIG.train,
        total_steps=total,
        init_modules=(f"ca={full_run}", f"fc={full_run}"),
        frozen=("ca", "fc"),
    )
    return CONFIG.replace(train=train)


def test_a_module_joins_a_trained_agent_without_retraining_the_others(
    full_run, tmp_path, monkeypatch
):
    import modqn.host.checkpoint as checkpoint
    from modqn.agent.loop import seed_keys
    from modqn.host.modules import initial_modules, with_modules
    from modqn.host.runner import compiled_trainer

    config = _adding_rg(full_run)
    out = train_run(config, tmp_path / "added", seeds=2, progress=False)
    source, added = load_run(full_run, "best"), load_run(out, "last")
    for i in (0, 1):  # loaded from the source's best checkpoint, seed by seed, and kept
        _assert_same_params(added.params[i], source.params[i])
    init, _ = compiled_trainer(config, 2)
    fresh = init(seed_keys(0, 2))
    assert any(
        not np.array_equal(a, b)
        for a, b in zip(_leaves(added.params[2]), _leaves(fresh.learner.params[2]), strict=True)
    )
    # Online and target networks both start from the loaded modules; rg stays the fresh one.
    start = with_modules(fresh, initial_modules(config, 2))
    for i in (0, 1):
        for tree in (start.learner.params[i], start.learner.target_params[i]):
            _assert_same_params(tree, source.params[i])
    _assert_same_params(start.learner.target_params[2], fresh.learner.params[2])

    # Resumed from a checkpoint, the sources are not read again; the result is as uninterrupted.
    part = tmp_path / "part"
    train_run(_adding_rg(full_run, total=200), part, seeds=2, progress=False)
    stopped_early = tmp_path / "stopped-early"  # stopped before its first checkpoint
    shutil.copytree(part, stopped_early)
    shutil.rmtree(stopped_early / "checkpoints")
    shutil.rmtree(stopped_early / "best")
    info = json.loads((stopped_early / "run.json").read_text())
    (stopped_early / "run.json").write_text(json.dumps(info | {"steps_done": 0}))
    with monkeypatch.context() as patch:
        patch.setattr(checkpoint, "load_modules", lambda *a, **k: pytest.fail("sources read"))
        train_run(config, part, seeds=2, resume=True, progress=False)
    # Without a checkpoint to resume from, the modules are loaded then.
    train_run(config, stopped_early, seeds=2, resume=True, progress=False)
    for run in (part, stopped_early):
        _assert_same_params(load_run(run, "last").params, added.params)


def test_bad_module_sources_fail_before_the_folder_is_touched(full_run, tmp_path):
    existing = tmp_path / "existing"
    shutil.copytree(full_run, existing)
    before = (existing / "metrics.csv").read_text()
    missing = CONFIG.replace(
        train=dataclasses.replace(CONFIG.train, init_modules=(f"rg={tmp_path / 'nowhere'}",))
    )
    with pytest.raises(ConfigError, match="train.init_modules rg: .*nowhere"):
        train_run(missing, existing, seeds=2, force=True, progress=False)
    with pytest.raises(ConfigError, match="train.init_modules ca: .* has 2 seeds, not 3"):
        train_run(_adding_rg(full_run), existing, seeds=3, force=True, progress=False)
    other_net = _adding_rg(full_run).replace(network=NetworkConfig(padding="VALID", hidden=8))
    with pytest.raises(ConfigError, match="train.init_modules: .*shapes differ"):
        train_run(other_net, existing, seeds=2, force=True, progress=False)
    other_view = other_net.replace(network=dataclasses.replace(CONFIG.network, border=1))
    with pytest.raises(ConfigError, match=r"ca: .* \('VALID', 0\), not \('VALID', 1\)"):
        train_run(other_view, existing, seeds=2, force=True, progress=False)
    with pytest.raises(ConfigError, match="train.init_modules ca: .*--force would replace"):
        train_run(_adding_rg(existing), existing, seeds=2, force=True, progress=False)
    with pytest.raises(ConfigError, match="seeds: must be positive"):  # before any source
        train_run(missing, existing, seeds=0, force=True, progress=False)
    assert (existing / "metrics.csv").read_text() == before


def test_a_one_seed_run_lends_its_module_to_every_seed(full_run, monkeypatch):
    import modqn.host.checkpoint as checkpoint

    two = load_run(full_run, "best")
    one = dataclasses.replace(
        two, seeds=(0,), params=jax.tree.map(lambda x: np.asarray(x)[1:], two.params)
    )
    monkeypatch.setattr(checkpoint, "load_run", lambda path, which="best": one)
    modules = checkpoint.load_modules({"fc": "one-seed-run"}, 3, CLEANER_SPEC)
    assert list(modules) == [1]
    for lent, own in zip(_leaves(modules[1]), _leaves(one.params[1]), strict=True):
        assert lent.shape == (3, *own.shape[1:])
        np.testing.assert_array_equal(lent, np.repeat(own, 3, axis=0))
    with pytest.raises(ConfigError, match="--swap: unknown objective 'xx'"):
        checkpoint.load_modules({"xx": "one-seed-run"}, 3, CLEANER_SPEC)


def test_a_frozen_module_without_decision_values_in_a_dv_agent_is_said(full_run, monkeypatch):
    import modqn.host.checkpoint as checkpoint
    from modqn.host.checkpoint import RunWarning
    from modqn.host.modules import initial_modules

    dv = load_run(full_run, "best")
    nodv_config = CONFIG.replace(train=dataclasses.replace(CONFIG.train, decision_values=False))
    assert not nodv_config.train.learns_decision_values
    nodv = dataclasses.replace(dv, config=nodv_config)
    monkeypatch.setattr(checkpoint, "load_run", lambda path, which="best": nodv)
    adding = _adding_rg(full_run)  # ca and fc loaded and frozen
    with pytest.warns(RunWarning) as said:
        initial_modules(adding, 2)
    assert sorted(str(w.message).split("=")[0] for w in said) == [
        "train.init_modules ca",
        "train.init_modules fc",
    ]
    assert all("learned no decision values" in str(w.message) for w in said)
    assert "d_fc in this MODQN-DV agent comes from an untrained head" in str(said[-1].message)
    # Not frozen, the decision value learns in this run; in a MODQN agent, it is not acted on.
    only_ca = dataclasses.replace(adding.train, frozen=("ca",))
    not_dv = dataclasses.replace(adding.train, decision_values=False)
    for train in (only_ca, not_dv):
        with warnings.catch_warnings(record=True) as caught:
            warnings.simplefilter("always")
            initial_modules(adding.replace(train=train), 2)
        assert [str(w.message).split("=")[0] for w in caught] == (
            ["train.init_modules ca"] if train is only_ca else []
        )
    # A source that learned decision values is not said.
    monkeypatch.setattr(checkpoint, "load_run", lambda path, which="best": dv)
    with warnings.catch_warnings(record=True) as caught:
        warnings.simplefilter("always")
        initial_modules(adding, 2)
    assert not caught


def test_a_cut_short_last_metrics_line_is_dropped_on_resume(full_run, part_run, tmp_path):
    part = _part_run(part_run, tmp_path)
    text = (part / "metrics.csv").read_text()
    (part / "metrics.csv").write_text(text + "0,99,1")  # stopped while writing its step
    with pytest.warns(RunWarning, match=r"metrics\.csv: its last line \(\d+\) is cut short"):
        train_run(CONFIG, part, seeds=2, resume=True, progress=False)
    assert read_metrics(part / "metrics.csv") == read_metrics(full_run / "metrics.csv")


def test_a_malformed_metrics_line_before_the_last_is_named(part_run, tmp_path):
    part = _part_run(part_run, tmp_path)
    lines = (part / "metrics.csv").read_text().splitlines()
    lines[2] = "0,2,oops"
    (part / "metrics.csv").write_text("\n".join(lines) + "\n")
    before = {p.name: p.stat().st_mtime_ns for p in part.iterdir()}
    with pytest.raises(RunError, match=r"metrics\.csv: line 3 is malformed"):
        train_run(CONFIG, part, seeds=2, resume=True, progress=False)
    after = {p.name: p.stat().st_mtime_ns for p in part.iterdir()}
    assert after == before  # nothing written


def test_a_missing_metrics_file_is_said_on_resume(part_run, tmp_path):
    part = _part_run(part_run, tmp_path)
    (part / "metrics.csv").unlink()
    with pytest.warns(RunWarning, match=r"metrics\.csv is missing: .* from step 200 on"):
        train_run(CONFIG, part, seeds=2, resume=True, progress=False)
    steps = {int(r["env_step"]) for r in read_metrics(part / "metrics.csv")}
    assert steps and min(steps) > 200


def test_a_run_being_trained_is_refused_and_kept(full_run, tmp_path):
    from modqn.host.lock import hold_run

    copy = tmp_path / "held"
    shutil.copytree(full_run, copy)
    before = (copy / "metrics.csv").read_text()
    # flock locks belong to an open file: a second open, here in the same process, conflicts
    # as another process's would.
    with hold_run(copy):
        for kwargs in ({"resume": True}, {"force": True}):
            with pytest.raises(RunError, match=r"another process is training this run"):
                train_run(_with_steps(500), copy, seeds=2, progress=False, **kwargs)
    assert (copy / "metrics.csv").read_text() == before
    assert (copy / "run.json").exists()
    # Released, it resumes; the lock file alone does not make a folder a run.
    train_run(_with_steps(500), copy, seeds=2, resume=True, progress=False)
    empty = tmp_path / "empty"
    empty.mkdir()
    (empty / ".lock").touch()
    train_run(CONFIG, empty, seeds=1, progress=False)


def test_force_empties_the_run_under_its_lock(full_run, tmp_path, monkeypatch):
    import modqn.host.run_folder as run_folder
    from modqn.host.lock import check_not_in_use

    copy = tmp_path / "replaced"
    shutil.copytree(full_run, copy)
    (copy / ".lock").touch()
    lock_inode = (copy / ".lock").stat().st_ino
    rmtree, refused = shutil.rmtree, []

    def checked_rmtree(path, *args, **kwargs):  # another process starting now is refused
        with pytest.raises(RunError, match="another process is training this run"):
            check_not_in_use(copy)
        refused.append(Path(path).name)
        rmtree(path, *args, **kwargs)

    monkeypatch.setattr(run_folder.shutil, "rmtree", checked_rmtree)
    run_folder.prepare_run_dir(copy, CONFIG, 1, 0, resume=False, force=True)
    assert "checkpoints" in refused
    assert [p.name for p in copy.iterdir()] == [".lock"]
    assert (copy / ".lock").stat().st_ino == lock_inode  # the same lock, never deleted


def test_an_interrupted_training_says_so_in_its_run_file(tmp_path, monkeypatch):
    import modqn.host.runner as runner

    compiled = runner.compiled_trainer

    def stopped(config, members):  # Ctrl-C during the third chunk
        init, run_chunk = compiled(config, members)

        def chunk(state, t0):
            if int(t0) == 2 * CONFIG.train.chunk_steps:
                raise KeyboardInterrupt
            return run_chunk(state, t0)

        return init, chunk

    monkeypatch.setattr(runner, "compiled_trainer", stopped)
    run = tmp_path / "stopped"
    with pytest.raises(KeyboardInterrupt):
        train_run(CONFIG, run, seeds=2, progress=False)
    info = json.loads((run / "run.json").read_text())
    assert info["status"] == "interrupted" and info["steps_done"] == 200


def test_a_second_ctrl_c_is_ignored_while_the_first_is_handled():
    import os
    import signal

    from modqn.host.signals import sigint_ignored

    before = signal.getsignal(signal.SIGINT)
    with sigint_ignored():
        assert signal.getsignal(signal.SIGINT) is signal.SIG_IGN
        os.kill(os.getpid(), signal.SIGINT)  # would raise KeyboardInterrupt here otherwise
    assert signal.getsignal(signal.SIGINT) is before


def test_objectives_of_a_gymnasium_env_are_refused_by_name():
    from modqn.config import EnvConfig
    from modqn.host.runner import env_spec

    config = Config(env=EnvConfig(id="deep-sea-treasure-v0", objectives=("treasure",)))
    with pytest.raises(ConfigError, match="env.objectives: selects objectives of JAX env"):
        env_spec(config)


def test_an_older_run_on_another_env_resumes_with_cleaners_options_in_its_config(tmp_path):
    """An older modqn wrote Cleaner's options into every run's config.json; its checksum in
    run.json is of what the file holds, and the run resumes. An edit is still seen."""
    from modqn.host.run_folder import prepare_run_dir

    config = CONFIG.replace(env=EnvConfig(id="deep-sea-treasure-v0"))
    older = config.to_dict()
    older["env"] |= {"min_chargers": 1, "max_chargers": 2}
    run = tmp_path / "run"
    run.mkdir()
    (run / "config.json").write_text(json.dumps(older, indent=2))
    sha = hashlib.sha256(json.dumps(older, sort_keys=True).encode()).hexdigest()
    info = {"format": RUN_FORMAT, "seeds": [0], "seed": 0, "steps_done": 0}
    (run / "run.json").write_text(json.dumps(info | {"config_sha256": sha, "config": older}))
    assert prepare_run_dir(run, config, 1, 0, resume=True, force=False) is True
    older["train"]["best_window"] += 1
    (run / "config.json").write_text(json.dumps(older, indent=2))
    with pytest.raises(ConfigError, match=r"was edited since the run wrote it: train.best_window"):
        prepare_run_dir(run, config, 1, 0, resume=True, force=False)
