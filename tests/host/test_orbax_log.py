"""Orbax's log during a save (`modqn.host.orbax_log`): into the run folder's orbax.log, not
the terminal; nothing written where nothing was logged."""

import logging

from modqn.host.orbax_log import LOG_NAME, orbax_log_kept


def test_orbax_errors_go_to_the_run_folder_and_not_the_terminal(tmp_path, caplog):
    absl = logging.getLogger("absl")
    handlers, propagate = list(absl.handlers), absl.propagate
    with orbax_log_kept(tmp_path):
        absl.warning("Saving checkpoint")
        try:
            raise ValueError("RESOURCE_EXHAUSTED: No space left on device")
        except ValueError:
            absl.error("_SignalingThread.run() raised an exception", exc_info=True)
    # Nothing reached the root logger, whose handlers (absl's, Python's) print to stderr.
    assert caplog.records == []
    lines = (tmp_path / LOG_NAME).read_text().splitlines()
    assert lines[0].endswith(" WARNING Saving checkpoint")
    assert lines[1].endswith(" ERROR _SignalingThread.run() raised an exception")
    assert lines[2] == "Traceback (most recent call last):"
    assert lines[-1] == "ValueError: RESOURCE_EXHAUSTED: No space left on device"
    assert (absl.handlers, absl.propagate) == (handlers, propagate)
    absl.warning("after the save")
    assert [r.getMessage() for r in caplog.records] == ["after the save"]


def test_nothing_is_written_where_nothing_is_logged_or_it_cannot_be(tmp_path, caplog):
    absl = logging.getLogger("absl")
    with orbax_log_kept(tmp_path):
        absl.info("below a warning")
    assert not (tmp_path / LOG_NAME).exists()
    missing = tmp_path / "gone"  # the file cannot be opened: dropped, not a logging error
    with orbax_log_kept(missing):
        absl.error("write failed")
    assert caplog.records == [] and not missing.exists()
