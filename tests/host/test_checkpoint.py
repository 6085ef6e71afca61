"""Checkpoint stores: packed saves, large leaves saved apart, damage caught by checksums,
checkpoints written before packing or before leaves were saved apart."""

import re

import jax
import jax.numpy as jnp
import orbax.checkpoint as ocp
import pytest
from test_packed import _assert_bits_equal, _tree

import modqn.host.checkpoint as checkpoint
from modqn.config import ConfigError
from modqn.host.checkpoint import CheckpointStore, make_file_folder


def test_checkpoints_written_before_packing_still_restore(tmp_path):
    tree = _tree()
    state, params = tree, tree["w"]
    meta = {"step": 5, "best_score": [1.0], "episodes": [2]}
    for folder, items in (("checkpoints", ("state", "params")), ("best", ("params",))):
        manager = ocp.CheckpointManager((tmp_path / folder).absolute())
        trees = {"state": state, "params": params}
        args = {name: ocp.args.StandardSave(trees[name]) for name in items}
        manager.save(5, args=ocp.args.Composite(**args, meta=ocp.args.JsonSave(meta)))
        manager.close()
    store = CheckpointStore(tmp_path, read_only=True)
    step, restored_state, best, restored_meta = store.restore_latest(state, params)
    assert step == 5 and restored_meta == meta
    _assert_bits_equal(restored_state, state)
    _assert_bits_equal(best, params)
    _assert_bits_equal(store.restore_params("last", params)[1], params)
    store.close()

    # ... and packed ones, written now, restore the same.
    store = CheckpointStore(tmp_path / "new")
    store.save(5, state, params, params, meta)
    assert (tmp_path / "new" / "checkpoints" / "5" / "packed_state").is_dir()
    step, restored_state, best, restored_meta = store.restore_latest(state, params)
    assert step == 5 and restored_meta == meta
    _assert_bits_equal(restored_state, state)
    _assert_bits_equal(best, params)
    store.close()


def test_large_leaves_are_saved_apart_and_older_checkpoints_restore_beside_them(
    tmp_path, monkeypatch
):
    obs = jax.random.randint(jax.random.key(0), (2, 20_000), 0, 256).astype(jnp.uint8)
    tree = {"obs": obs, "obs_t": obs[::-1], "n": jnp.arange(3), "w": jnp.linspace(0, 1, 5)}
    meta = {"step": 1, "best_score": [0.0], "episodes": [0]}
    monkeypatch.setattr(checkpoint, "LARGE_LEAF_BYTES", None)  # as before leaves went apart
    old = CheckpointStore(tmp_path / "old")
    old.save(1, tree, tree["w"], tree["w"], meta)
    old.close()
    monkeypatch.setattr(checkpoint, "LARGE_LEAF_BYTES", 10_000)  # the two uint8 leaves
    new = CheckpointStore(tmp_path / "new")
    new.save(1, tree, tree["w"], tree["w"], meta)
    new.close()
    folders = {name: tmp_path / name / "checkpoints" / "1" for name in ("old", "new")}
    assert not (folders["old"] / "large_state").exists()
    assert (folders["new"] / "large_state").is_dir()
    assert not (folders["new"] / "large_params").exists()  # no leaf of the params is large
    for name in ("old", "new"):
        store = CheckpointStore(tmp_path / name, read_only=True)
        step, state, best, restored_meta = store.restore_latest(tree, tree["w"])
        assert step == 1 and restored_meta == meta
        _assert_bits_equal(state, tree)
        _assert_bits_equal(best, tree["w"])
        store.close()
    # Damage in a leaf saved apart is caught by its checksum, as in the packed arrays.
    files = [f for f in (folders["new"] / "large_state").rglob("*") if f.is_file()]
    data_file = max(files, key=lambda f: f.stat().st_size)
    data = bytearray(data_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    data_file.write_bytes(bytes(data))
    store = CheckpointStore(tmp_path / "new", read_only=True)
    with pytest.warns(UserWarning, match="large_state"), pytest.raises(checkpoint.RunError):
        store.restore_latest(tree, tree["w"])
    store.close()


def test_bytes_changed_on_disk_are_caught_and_the_previous_checkpoint_restores(tmp_path):
    tree = {"w": jnp.arange(100_000, dtype=jnp.float32), "n": jnp.arange(10)}
    meta = {"step": 1, "best_score": [0.0], "episodes": [0]}
    store = CheckpointStore(tmp_path, keep=3)
    store.save(1, tree, tree["w"], tree["w"], meta)
    store.save(2, tree, tree["w"], tree["w"], {**meta, "step": 2})
    store.close()
    # One byte of the state's float32 data (stored uncompressed: Orbax itself reads it back
    # without complaint).
    files = [f for f in (tmp_path / "checkpoints" / "2" / "packed_state").rglob("*") if f.is_file()]
    data_file = max(files, key=lambda f: f.stat().st_size)
    data = bytearray(data_file.read_bytes())
    data[len(data) // 2] ^= 0xFF
    data_file.write_bytes(bytes(data))
    store = CheckpointStore(tmp_path, keep=3)
    with pytest.warns(UserWarning) as said:
        step, state, best, restored_meta = store.restore_latest(tree, tree["w"])
    store.close()
    damaged, moved = (str(w.message) for w in said)
    assert re.search("checkpoints/2 is damaged \\(ChecksumError", damaged)
    assert re.search("resuming from step 1: moved checkpoints/2, best/2 to .*set_aside$", moved)
    assert step == 1 and restored_meta == meta  # the checksums are not part of the meta
    _assert_bits_equal(state, tree)
    assert (tmp_path / "set_aside" / "checkpoints" / "2").is_dir()


def test_a_file_to_write_is_tried_before_the_work_and_nothing_is_left(tmp_path):
    new = tmp_path / "plots" / "sets.png"
    assert make_file_folder(new, "plot") == new
    assert new.parent.is_dir() and not new.exists()  # its folder made, no empty file left
    old = tmp_path / "old.png"
    old.write_bytes(b"kept")
    make_file_folder(old, "plot")
    assert old.read_bytes() == b"kept"
    with pytest.raises(ConfigError, match="plot: .* is a folder, not a file name"):
        make_file_folder(tmp_path, "plot")
    (tmp_path / "dangling").mkdir()  # a link to a folder that is not there
    (tmp_path / "dangling" / "x.png").symlink_to(tmp_path / "no" / "such" / "target")
    with pytest.raises(ConfigError, match=r"plot: cannot write .*x\.png \(No such file"):
        make_file_folder(tmp_path / "dangling" / "x.png", "plot")
