"""The run folder's lock: one holder at a time, released however the holder ends."""

import subprocess
import sys

import pytest

from modqn.host.checkpoint import RunError
from modqn.host.lock import LOCK_NAME, check_not_in_use, hold_run


def test_a_held_folder_is_refused_until_its_holder_lets_go(tmp_path):
    with hold_run(tmp_path):
        with pytest.raises(RunError, match="another process is training this run"):
            check_not_in_use(tmp_path)
        with (
            pytest.raises(RunError, match="another process is training this run"),
            hold_run(tmp_path),
        ):
            pass
    check_not_in_use(tmp_path)
    with pytest.raises(ValueError), hold_run(tmp_path):  # an error in the block releases it too
        raise ValueError
    with hold_run(tmp_path):
        pass


def test_the_lock_of_a_killed_process_is_free(tmp_path):
    # The lock file stays behind; the lock itself ended with its process.
    script = (
        "import sys, time; from modqn.host.lock import hold_run\n"
        "with hold_run(sys.argv[1]):\n print('held', flush=True); time.sleep(60)"
    )
    argv = [sys.executable, "-c", script, str(tmp_path)]
    with subprocess.Popen(argv, stdout=subprocess.PIPE, text=True) as holder:
        assert holder.stdout.readline().strip() == "held"
        with pytest.raises(RunError, match="another process"):
            check_not_in_use(tmp_path)
        holder.kill()
    assert (tmp_path / LOCK_NAME).is_file()
    check_not_in_use(tmp_path)


def test_a_lock_file_that_cannot_be_opened_is_named(tmp_path):
    (tmp_path / LOCK_NAME).mkdir()
    with (
        pytest.raises(RunError, match=r"\.lock: cannot open the run's lock file"),
        hold_run(tmp_path),
    ):
        pass
