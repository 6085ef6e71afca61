"""Live training curves: the TensorBoard event files and the offline W&B run files hold the
values of metrics.csv, from the jitted loop and the host loop, and a resume logs no step
twice."""

import csv
import json
import struct
from pathlib import Path

import numpy as np
import pytest

from modqn.cli import main
from modqn.config import Config
from modqn.host import loggers
from modqn.host.job import Job
from modqn.host.live_log import LOGGED_STEPS, LiveLog, loss_values
from modqn.host.run_folder import RunFolder

TRAIN = ["train", "--preset", "smoke", "--no-progress"]
OBJECTIVES = ("fc", "rg", "ca")  # Cleaner's, as metrics.csv names them


def csv_rows(run: Path, seed: int) -> list[dict]:
    with open(run / "metrics.csv", newline="") as f:
        return [r for r in csv.DictReader(f) if int(r["seed"]) == seed]


def tensorboard_scalars(run: Path, seed: int) -> dict[str, list[tuple[int, float]]]:
    """Each tag's (step, value) pairs as TensorBoard reads them (purged events left out)."""
    from tensorboard.backend.event_processing.event_accumulator import EventAccumulator

    events = EventAccumulator(
        str(run / "logs" / "tensorboard" / f"seed_{seed}"), size_guidance={"scalars": 0}
    )
    events.Reload()
    return {
        tag: [(e.step, e.value) for e in events.Scalars(tag)] for tag in events.Tags()["scalars"]
    }


def wandb_records(path: Path):
    """The records of a .wandb file: W&B's LevelDB-style log of 32 KiB blocks after a 7-byte
    header, each record in pieces (full, or first, middle..., last) with a 7-byte header."""
    from wandb.proto import wandb_internal_pb2

    data = path.read_bytes()
    assert data[:4] == b":W&B"
    position, pending = 7, b""
    while position + 7 <= len(data):
        if 32768 - position % 32768 < 7:  # a block's tail too short for a header: padding
            position += 32768 - position % 32768
            continue
        _, length, kind = struct.unpack("<IHB", data[position : position + 7])
        if kind == 0:
            break
        pending += data[position + 7 : position + 7 + length]
        position += 7 + length
        if kind in (1, 4):  # full, last
            record = wandb_internal_pb2.Record()
            record.ParseFromString(pending)
            yield record
            pending = b""


def wandb_history(run: Path, seed: int) -> dict[str, list[tuple[int, float]]]:
    """Each key's (env_step, value) pairs over every offline call of the seed's W&B run."""
    run_id = json.loads((run / "logs" / "wandb_ids.json").read_text())["ids"][str(seed)]
    files = sorted((run / "logs" / "wandb").glob(f"offline-run-*-{run_id}/run-{run_id}.wandb"))
    assert files
    history: dict[str, list[tuple[int, float]]] = {"_step": []}
    for path in files:
        for record in wandb_records(path):
            if record.WhichOneof("record_type") != "history":
                continue
            row = {
                item.key or "/".join(item.nested_key): item.value_json
                for item in record.history.item
            }
            step = int(json.loads(row["env_step"]))
            history["_step"].append((step, int(json.loads(row["_step"]))))
            for key, value in row.items():
                if not key.startswith("_") and key != "env_step":
                    history.setdefault(key, []).append((step, float(json.loads(value))))
    return history


def assert_episodes_match(logged: dict, rows: list[dict], as_float=float) -> None:
    """Each episode value of `logged` at the steps and with the values of metrics.csv."""
    names = {"total": "total", "length": "length"}
    names |= {f"ret_{o}": f"ret_{o}" for o in OBJECTIVES} | {f"d_{o}": f"d_{o}" for o in OBJECTIVES}
    for tag, column in names.items():
        expected = [(int(r["env_step"]), as_float(float(r[column]))) for r in rows]
        assert logged[f"episode/{tag}"] == expected, tag


@pytest.fixture
def offline_wandb(monkeypatch):
    pytest.importorskip("wandb")
    pytest.importorskip("tensorboard")
    monkeypatch.setenv("WANDB_MODE", "offline")
    monkeypatch.setenv("WANDB_SILENT", "true")


def test_the_jitted_loop_logs_metrics_csv_and_a_resume_continues_without_a_step_twice(
    tmp_path, offline_wandb
):
    run = tmp_path / "run"
    first = [*TRAIN, "--seeds", "2", "--train.total-steps", "200", "--out", str(run)]
    assert main([*first, "--log", "tensorboard", "wandb"]) == 0
    # As a call stopped after logging past its last checkpoint leaves it: a value at step 250.
    from tensorboardX import SummaryWriter

    with SummaryWriter(str(run / "logs" / "tensorboard" / "seed_0")) as writer:
        writer.add_scalar("episode/total", 999.0, global_step=250)
    logged = json.loads((run / "logs" / LOGGED_STEPS).read_text())
    assert logged == {"tensorboard": 200, "wandb": 200}
    (run / "logs" / LOGGED_STEPS).write_text(json.dumps(logged | {"tensorboard": 250}))

    # The resume keeps the run's backends.
    assert main(["train", "--resume", str(run), "--train.total-steps", "300", "--no-progress"]) == 0
    assert json.loads((run / "logs" / LOGGED_STEPS).read_text()) == {
        "tensorboard": 300,
        "wandb": 300,
    }
    for seed in (0, 1):
        rows = csv_rows(run, seed)
        assert max(int(r["env_step"]) for r in rows) > 200  # the resume's episodes are there
        board, history = tensorboard_scalars(run, seed), wandb_history(run, seed)
        assert_episodes_match(board, rows, lambda x: float(np.float32(x)))
        assert_episodes_match(history, rows)
        # W&B's own step goes on across the two offline calls, as a sync takes them.
        rows_logged = [n for _, n in history["_step"]]
        assert rows_logged == list(range(len(rows_logged)))
        kept = json.loads((run / "logs" / "wandb_ids.json").read_text())["rows"]
        assert kept[str(seed)] == len(rows_logged)
        for logged in (board, history):
            # Per chunk: the smoke preset's epsilon (in float32, as acting computes it), 1 to
            # 0.1 over its first 200 steps.
            steps, epsilon = zip(*logged["train/epsilon"], strict=True)
            assert steps == (100, 200, 300)
            np.testing.assert_allclose(epsilon, [0.55, 0.1, 0.1], rtol=1e-6)
            assert [s for s, _ in logged["train/loss"]] == [100, 200, 300]
            for step, loss in logged["train/loss"]:
                parts = [
                    dict(logged[f"train/{n}_{o}"])[step]
                    for n in ("loss_q", "loss_decision_value", "loss_scaling")
                    for o in OBJECTIVES
                ]
                np.testing.assert_allclose(loss, sum(parts), rtol=1e-5)
            assert all(rate > 0 for _, rate in logged["train/steps_per_s"])
            best = [v for _, v in logged["selection/best_total"]]
            assert best == sorted(best)  # model selection's best score never falls


def test_the_host_loop_logs_metrics_csv(tmp_path):
    pytest.importorskip("tensorboard")
    run = tmp_path / "run"
    args = ["--env", "deep-sea-treasure-v0", "--train.chunk-steps", "100"]
    assert (
        main(
            [*TRAIN, *args, "--train.total-steps", "200", "--out", str(run), "--log", "tensorboard"]
        )
        == 0
    )
    board, rows = tensorboard_scalars(run, 0), csv_rows(run, 0)
    assert rows
    for column in ("ret_treasure", "ret_time", "total", "length", "d_treasure", "d_time"):
        expected = [(int(r["env_step"]), float(np.float32(float(r[column])))) for r in rows]
        assert board[f"episode/{column}"] == expected, column
    assert [s for s, _ in board["train/epsilon"]] == [100, 200]


def test_a_missing_package_or_an_unknown_backend_fails_before_any_work(
    tmp_path, capsys, monkeypatch
):
    real_import = loggers.importlib.import_module

    def no_wandb(name, *args):
        if name == "wandb":
            raise ModuleNotFoundError("No module named 'wandb'")
        return real_import(name, *args)

    monkeypatch.setattr(loggers.importlib, "import_module", no_wandb)
    for backend, message in (
        (
            "wandb",
            "--log wandb needs the wandb package, which is not installed: "
            "pip install 'modqn[wandb]'",
        ),
        ("mlflow", "--log: unknown backend 'mlflow' (one of tensorboard, wandb)"),
    ):
        out = tmp_path / backend
        assert main([*TRAIN, "--out", str(out), "--log", backend]) == 2
        assert message in capsys.readouterr().err and not out.exists()


def test_loss_values_name_each_objective_and_sum_what_the_variant_minimises():
    losses = np.array([[1.0, 2.0], [0.5, 0.0], [0.25, 0.125]], np.float32)  # [3, O]
    parts = {
        "train/loss_q_a": 1.0,
        "train/loss_q_b": 2.0,
        "train/loss_decision_value_a": 0.5,
        "train/loss_decision_value_b": 0.0,
        "train/loss_scaling_a": 0.25,
        "train/loss_scaling_b": 0.125,
    }
    assert loss_values(losses, ("a", "b"), True) == parts | {"train/loss": 3.875}
    assert loss_values(losses, ("a", "b"), False) == parts | {"train/loss": 3.0}


class Recorder:
    """A backend in a few lines: what it was given, in order."""

    opened: list = []

    def __init__(self, target):
        self.target, self.calls = target, []
        Recorder.opened.append(self)

    def log(self, seed, step, values):
        self.calls.append((seed, step, dict(values)))

    def flush(self):
        self.calls.append("flush")

    def close(self):
        self.calls.append("close")


def test_a_backend_new_to_a_resumed_run_gets_the_episodes_it_lacks(tmp_path, monkeypatch):
    monkeypatch.setitem(loggers.BACKENDS, "recorder", loggers.Backend(Recorder, "json", "x"))
    monkeypatch.setattr(Recorder, "opened", [])
    out = tmp_path / "run"
    (out / "logs").mkdir(parents=True)
    (out / "logs" / LOGGED_STEPS).write_text(json.dumps({"recorder": 100, "tensorboard": 300}))
    row = dict.fromkeys([f"ret_{o}" for o in OBJECTIVES] + [f"d_{o}" for o in OBJECTIVES], "0")
    rows = [
        row
        | {
            "seed": "3",
            "episode": str(i + 1),
            "env_step": str(step),
            "total": str(step / 10),
            "length": "5",
        }
        for i, step in enumerate((50, 100, 150, 200))
    ]
    folder = RunFolder(
        Job("run", Config.smoke(), out, seeds=1, seed=3),
        info={"seeds": [3], "variant": "dv"},
        resuming=True,
        modules={},
        step=200,
        rows=rows,
    )
    live = LiveLog(folder, ["recorder"], OBJECTIVES)
    (recorder,) = Recorder.opened
    assert (recorder.target.resume_step, recorder.target.logged_step) == (100, 100)
    assert recorder.target.seeds == (3,)
    assert (recorder.target.config["variant"], recorder.target.config["algorithm"]) == (
        "dv",
        "MODQN-DV",
    )
    totals = [
        call if call == "flush" else call[:2] + (call[2]["episode/total"],)
        for call in recorder.calls
    ]
    assert totals == [(3, 150, 15.0), (3, 200, 20.0), "flush"]
    live.close()
    assert recorder.calls[-1] == "close"
    # Where each backend stands, another's entry kept.
    assert json.loads((out / "logs" / LOGGED_STEPS).read_text()) == {
        "recorder": 200,
        "tensorboard": 300,
    }


def test_reproduce_hands_its_backends_to_both_variants(tmp_path, monkeypatch):
    from modqn.apps import reproduce
    from modqn.host import runner

    trained = []
    monkeypatch.setattr(runner, "train_runs", lambda jobs, progress: trained.extend(jobs))
    reproduce.train_variants(
        Config.smoke(), 2, tmp_path, progress=False, parallel="off", log=("tensorboard",)
    )
    assert [(job.name, job.log) for job in trained] == [
        ("dv", ("tensorboard",)),
        ("nodv", ("tensorboard",)),
    ]
    assert Job.from_json(trained[0].to_json()) == trained[0]  # as a worker process reads it


def test_a_baselines_episodes_are_logged_under_modqns_names(tmp_path, monkeypatch):
    import gymnasium
    import mo_gymnasium  # noqa: F401  (registers deep-sea-treasure-v0)

    from modqn.apps import compare

    monkeypatch.setitem(loggers.BACKENDS, "recorder", loggers.Backend(Recorder, "json", "x"))
    monkeypatch.setattr(Recorder, "opened", [])
    setup = compare.EnvSetup("deep-sea-treasure-v0", steps=100, ref_point=(0.0, -25.0))
    logs, on_episode = compare.baseline_curves("Envelope", setup, 7, tmp_path, ["recorder"])
    rows = []
    env = compare.EpisodeLog(gymnasium.make("deep-sea-treasure-v0"), rows, on_episode)
    env.reset(seed=0)
    env.step(1)  # down: the first treasure, 0.7, after one step
    (recorder,) = Recorder.opened
    assert recorder.target.folder == tmp_path / "runs" / "deep-sea-treasure-v0-Envelope-seed7"
    assert recorder.target.config == {"algorithm": "Envelope", "env": {"id": setup.id}}
    assert rows == [(1, 0.699999988079071, -1.0)]
    ret = float(np.float32(0.7))
    assert recorder.calls == [
        (7, 1, {"episode/ret_treasure": ret, "episode/ret_time": -1.0, "episode/total": ret - 1})
    ]
