"""launch's children forked from its own process (sim_bridge.launch.processes.ForkedChild): what a child gets
and how it ends are those of the ``Popen([python, -m, module, ...], start_new_session=True, stdin=DEVNULL)``
it replaces."""
from __future__ import annotations

import os
import signal
import subprocess
import sys
import time

import pytest

from sim_bridge.launch.processes import ForkedChild

pytestmark = pytest.mark.skipif(not hasattr(os, "fork"), reason="POSIX fork")


def _ended(child: ForkedChild, timeout: float = 10.0) -> tuple[int, str, str]:
    code = child.wait(timeout)
    out, err = child.stdout.read(), child.stderr.read()
    _close(child)
    return code, out, err


def _close(child: ForkedChild) -> None:
    child.stdout.close()
    child.stderr.close()


def _report(argv):
    held = int(argv[0])
    try:
        os.fstat(held)
        inherited = "open"
    except OSError:
        inherited = "closed"
    print(f"args {argv[1:]} session {os.getsid(0) == os.getpid()} stdin {sys.stdin.read()!r} fd {inherited} "
          f"env {os.environ.get('FORKED_CHILD_TEST')} term {signal.getsignal(signal.SIGTERM) == signal.SIG_DFL}")
    print("to stderr", file=sys.stderr)
    return 3


def test_the_child_gets_a_session_devnull_its_pipes_default_signals_and_no_other_descriptor():
    r, w = os.pipe()
    previous = signal.signal(signal.SIGTERM, lambda *_: None)       # the parent's handler is not the child's
    try:
        child = ForkedChild(_report, [str(w), "a", "b"], {"FORKED_CHILD_TEST": "yes"}, name="adrc-test")
        code, out, err = _ended(child)
    finally:
        signal.signal(signal.SIGTERM, previous)
        os.close(r)
        os.close(w)
    assert code == 3 and child.returncode == 3 and child.poll() == 3
    assert out == "args ['a', 'b'] session True stdin '' fd closed env yes term True\n"
    assert err == "to stderr\n"
    assert "FORKED_CHILD_TEST" not in os.environ


def _exit_with(argv):
    if argv[0] == "text":
        raise SystemExit("one line of why")
    if argv[0] == "crash":
        raise ValueError("boom")
    if argv[0] == "none":
        raise SystemExit(None)
    raise SystemExit(int(argv[0]))


@pytest.mark.parametrize("how, code, err", [("text", 1, "one line of why\n"), ("crash", 1, "ValueError: boom"),
                                            ("none", 0, ""), ("2", 2, "")])
def test_exit_codes_are_mains(how, code, err):
    got, _, text = _ended(ForkedChild(_exit_with, [how], {}))
    assert got == code and err in text


def _sleep(_argv):
    time.sleep(30)
    return 0


def test_signals_end_it_as_a_process_and_wait_times_out_as_popen():
    child = ForkedChild(_sleep, [], {}, name="adrc-sleeper")
    try:
        with pytest.raises(subprocess.TimeoutExpired):
            child.wait(0.2)
        assert child.poll() is None
        if sys.platform.startswith("linux"):
            with open(f"/proc/{child.pid}/comm") as f:
                assert f.read().strip() == "adrc-sleeper"        # what ps, top and pgrep show
        child.send_signal(signal.SIGTERM)
        assert child.wait(10) == -signal.SIGTERM
        child.send_signal(signal.SIGTERM)                        # ended: nothing is signalled, no error
    finally:
        if child.poll() is None:
            child.kill()
            child.wait(10)
        _close(child)


def _interruptible(argv):
    """Sleeps until Ctrl-C; returns 130 when KeyboardInterrupt is caught (as the project's commands do), or lets
    it through with ``argv == ["uncaught"]``."""
    try:
        print("ready", flush=True)      # inside the try: the test's Ctrl-C may come as soon as this is out
        time.sleep(30)
    except KeyboardInterrupt:
        if argv == ["uncaught"]:
            raise
        return 130
    return 0


@pytest.mark.parametrize("how, code", [("caught", 130), ("uncaught", -signal.SIGINT)])
def test_ctrl_c_is_a_keyboard_interrupt_as_in_a_fresh_interpreter(how, code):
    """SIGINT raises KeyboardInterrupt in the child (Python's own handler, not the parent's nor SIG_DFL); one that
    nobody catches ends the child by SIGINT, as an interpreter ends."""
    previous = signal.signal(signal.SIGINT, signal.SIG_IGN)           # the parent ignores it meanwhile
    try:
        child = ForkedChild(_interruptible, [how], {})
        assert child.stdout.readline() == "ready\n"
        child.send_signal(signal.SIGINT)
        assert child.wait(10) == code
        if how == "uncaught":
            assert "KeyboardInterrupt" in child.stderr.read()
    finally:
        signal.signal(signal.SIGINT, previous)
        if child.poll() is None:
            child.kill()
            child.wait(10)
        _close(child)

