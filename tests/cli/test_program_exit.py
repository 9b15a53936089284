"""``rigdrive.cli.run``, the program's entry: the exit codes of ``main`` as ``sys.exit`` gives
them, output flushed and exit handlers run before the fast exit, and the interpreter's own
exit where a thread still runs."""

from __future__ import annotations

import subprocess
import sys
import threading
from collections.abc import Callable
from pathlib import Path

import numpy as np
import pytest

import drivefiles
from drivefiles import TimeHistory
from rigdrive import cli


class FastExit(Exception):
    """Raised in place of ``os._exit``, with its code."""


@pytest.fixture
def handlers_run(monkeypatch: pytest.MonkeyPatch) -> list[str]:
    """What ``run`` does in place of running the exit handlers (which, run for real, would
    end those of the test process itself)."""
    calls: list[str] = []
    monkeypatch.setattr(cli.atexit, "_run_exitfuncs", lambda: calls.append("handlers"))
    return calls


@pytest.fixture
def ended(monkeypatch: pytest.MonkeyPatch, handlers_run: list[str]
          ) -> Callable[[Callable[[], object]], int]:
    """``ended(main) -> code``: run ``cli.run`` with ``main`` in place of the CLI's, and the
    code it hands to ``os._exit`` (a normal exit, ``sys.exit``, gives -1)."""

    def raise_fast_exit(code: int) -> None:
        raise FastExit(code)

    def end(main: Callable[[], object]) -> int:
        monkeypatch.setattr(cli, "main", main)
        monkeypatch.setattr(cli.os, "_exit", raise_fast_exit)
        try:
            cli.run()
        except FastExit as exc:
            return int(exc.args[0])
        except SystemExit:
            return -1
        raise AssertionError("run() returned")

    return end


def exiting(code: object) -> Callable[[], object]:
    def main() -> object:
        sys.exit(code)

    return main


@pytest.mark.parametrize(("main", "code"), [
    (lambda: None, 0), (lambda: 3, 3), (exiting(None), 0), (exiting(0), 0), (exiting(2), 2),
    (exiting(130), 130)])
def test_run_exits_with_the_code_sys_exit_would(
        ended: Callable[[Callable[[], object]], int], main: Callable[[], object],
        code: int) -> None:
    assert ended(main) == code


def test_run_prints_a_message_exit_and_exits_1(
        ended: Callable[[Callable[[], object]], int], capsys: pytest.CaptureFixture[str]) -> None:
    assert ended(exiting("no such thing")) == 1
    assert capsys.readouterr().err == "no such thing\n"


def test_run_calls_the_exit_handlers_before_it_exits(
        ended: Callable[[Callable[[], object]], int], handlers_run: list[str]) -> None:
    assert ended(lambda: None) == 0
    assert handlers_run == ["handlers"]


@pytest.mark.parametrize("closed", ["stdout", "stderr"])
def test_run_exits_as_the_command_did_when_started_without_an_output_stream(
        ended: Callable[[Callable[[], object]], int], monkeypatch: pytest.MonkeyPatch,
        closed: str) -> None:
    """Python sets a stream that was closed at start (``>&-``) to None: nothing to flush."""
    monkeypatch.setattr(sys, closed, None)
    assert ended(lambda: None) == 0
    assert ended(exiting(2)) == 2


def test_run_leaves_the_exit_to_the_interpreter_while_a_thread_runs(
        ended: Callable[[Callable[[], object]], int]) -> None:
    release = threading.Event()
    worker = threading.Thread(target=release.wait)
    worker.start()
    try:
        assert ended(lambda: None) == -1  # sys.exit: the interpreter joins the thread
    finally:
        release.set()
        worker.join()


def test_the_program_writes_whole_files_and_output_then_exits(tmp_path: Path) -> None:
    """The installed entry, as a process: the converted file is whole and the output (more
    than a pipe's buffer would hold unflushed) arrives."""
    rng = np.random.default_rng(3)
    source = tmp_path / "field.csv"
    history = TimeHistory(rng.standard_normal((3, 5000)), 512.0, ("a", "b", "c"),
                          ("m/s^2",) * 3)
    drivefiles.write(history, source)
    converted = tmp_path / "field.rsp"
    completed = subprocess.run(
        [sys.executable, "-m", "rigdrive", "convert", str(source), str(converted)],
        capture_output=True, text=True, check=False, timeout=120)
    assert completed.returncode == 0, completed.stderr
    back = drivefiles.read(converted)
    np.testing.assert_allclose(back.values, history.values,
                               atol=2e-4 * np.abs(history.values).max())
    completed = subprocess.run([sys.executable, "-m", "rigdrive", "info", str(converted)],
                               capture_output=True, text=True, check=False, timeout=120)
    assert completed.returncode == 0, completed.stderr
    assert all(name in completed.stdout for name in history.names)
    completed = subprocess.run([sys.executable, "-m", "rigdrive", "info", str(tmp_path)],
                               capture_output=True, text=True, check=False, timeout=120)
    assert completed.returncode == 2
    assert completed.stderr.startswith("rigdrive: error: ")
    closed = subprocess.run(f"'{sys.executable}' -m rigdrive info '{converted}' >&-",
                            shell=True, capture_output=True, text=True, check=False,
                            timeout=120)
    assert (closed.returncode, closed.stderr) == (0, "")
