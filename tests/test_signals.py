"""The signal guards (gimbalctl.signals), in the test process's main thread."""
from __future__ import annotations

import signal
import threading

import pytest

from gimbalctl.signals import DeferSignals, Terminated, interrupt_on


@pytest.fixture(autouse=True)
def _deliverable_sigint():
    """Python's own Ctrl-C handler for each test, whatever the suite was started with (a background
    job of a non-interactive shell starts with SIGINT ignored); put back afterwards."""
    old = signal.signal(signal.SIGINT, signal.default_int_handler)
    yield
    signal.signal(signal.SIGINT, old)


def _kill(sig: int) -> None:
    """``sig`` to this process's main thread: its Python handler runs before this returns."""
    signal.pthread_kill(threading.main_thread().ident, sig)


def test_sigterm_raises_terminated_while_active_and_the_old_handler_comes_back():
    before = signal.getsignal(signal.SIGTERM)
    restore = interrupt_on()
    try:
        with pytest.raises(Terminated):
            _kill(signal.SIGTERM)
        assert issubclass(Terminated, KeyboardInterrupt)
    finally:
        assert restore() is True
    assert signal.getsignal(signal.SIGTERM) == before


def test_only_if_default_leaves_someone_elses_handler_alone():
    caught = []
    old = signal.signal(signal.SIGTERM, lambda s, f: caught.append(s))
    try:
        restore = interrupt_on(only_if_default=True)
        _kill(signal.SIGTERM)                      # still the other handler: no exception
        assert caught == [signal.SIGTERM]
        restore()
        assert signal.getsignal(signal.SIGTERM) is not signal.SIG_DFL
    finally:
        signal.signal(signal.SIGTERM, old)


def test_nested_guards_restore_in_order():
    before = signal.getsignal(signal.SIGTERM)
    outer = interrupt_on()
    inner = interrupt_on()                         # already ours: nothing to replace
    inner()
    with pytest.raises(Terminated):                # the outer guard still holds
        _kill(signal.SIGTERM)
    outer()
    assert signal.getsignal(signal.SIGTERM) == before


def test_sigint_can_be_routed_too():
    restore = interrupt_on(signal.SIGTERM, signal.SIGINT)
    try:
        with pytest.raises(KeyboardInterrupt) as ei:
            _kill(signal.SIGINT)
        assert not isinstance(ei.value, Terminated)
    finally:
        restore()
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_defer_holds_ctrl_c_until_the_block_ends():
    done = []
    with pytest.raises(KeyboardInterrupt):
        with DeferSignals():
            _kill(signal.SIGINT)
            _kill(signal.SIGINT)                   # a second one changes nothing
            done.append("torque off")
    assert done == ["torque off"]
    assert signal.getsignal(signal.SIGINT) is signal.default_int_handler


def test_defer_replays_sigterm_through_the_guard():
    restore = interrupt_on()
    try:
        with pytest.raises(Terminated):
            with DeferSignals():
                _kill(signal.SIGTERM)
    finally:
        restore()


def test_guards_do_nothing_outside_the_main_thread():
    out = {}

    def worker() -> None:
        r = interrupt_on()
        out["restore"] = r()
        with DeferSignals() as d:
            out["saved"] = dict(d.saved)

    t = threading.Thread(target=worker)
    t.start()
    t.join()
    assert out == {"restore": True, "saved": {}}
