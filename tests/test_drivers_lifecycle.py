"""The drivers' lifecycle state machine (ros2_control-like), with a recording component."""

from __future__ import annotations

import pytest

from drivers.lifecycle import Lifecycle, State, TransitionError


class Recorder:
    """Records its callbacks; ``fail_on`` names one that raises; ``recovers`` for on_error."""

    def __init__(self, fail_on: str = "", recovers: bool = True) -> None:
        self.calls: list[str] = []
        self.fail_on = fail_on
        self.recovers = recovers

    def _call(self, name: str) -> None:
        self.calls.append(name)
        if name == self.fail_on:
            raise OSError(f"{name} failed")

    def on_configure(self) -> None:
        self._call("configure")

    def on_activate(self) -> None:
        self._call("activate")

    def on_deactivate(self) -> None:
        self._call("deactivate")

    def on_cleanup(self) -> None:
        self._call("cleanup")

    def on_error(self, error: BaseException) -> bool:
        self.calls.append(f"error: {error}")
        return self.recovers


def test_normal_path() -> None:
    component = Recorder()
    lifecycle = Lifecycle(component, "test")
    lifecycle.configure()
    lifecycle.activate()
    assert lifecycle.state is State.ACTIVE
    lifecycle.deactivate()
    lifecycle.cleanup()
    assert lifecycle.state is State.UNCONFIGURED
    assert component.calls == ["configure", "activate", "deactivate", "cleanup"]


def test_transitions_out_of_order_are_refused() -> None:
    lifecycle = Lifecycle(Recorder(), "test")
    with pytest.raises(TransitionError, match="cannot activate in state unconfigured"):
        lifecycle.activate()
    assert lifecycle.state is State.UNCONFIGURED


def test_failing_transition_goes_through_error_and_recovers() -> None:
    component = Recorder(fail_on="activate")
    lifecycle = Lifecycle(component, "test")
    lifecycle.configure()
    with pytest.raises(OSError, match="activate failed"):
        lifecycle.activate()
    assert lifecycle.state is State.UNCONFIGURED  # on_error said it can be configured again
    assert component.calls[-1] == "error: activate failed"
    assert isinstance(lifecycle.last_error, OSError)


def test_unrecoverable_error_finalizes() -> None:
    component = Recorder(recovers=False)
    lifecycle = Lifecycle(component, "test")
    lifecycle.configure()
    lifecycle.activate()
    lifecycle.fail(RuntimeError("bus gone"))
    assert lifecycle.state is State.FINALIZED


def test_shutdown_deactivates_and_cleans_up_even_if_they_fail() -> None:
    component = Recorder(fail_on="deactivate")
    lifecycle = Lifecycle(component, "test")
    lifecycle.configure()
    lifecycle.activate()
    lifecycle.shutdown()
    assert lifecycle.state is State.FINALIZED
    assert component.calls == ["configure", "activate", "deactivate", "cleanup"]
