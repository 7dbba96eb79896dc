"""SIGKILL of the controller at random moments against the simulated base, and what it cost.

A ``sspql sim-base`` runs for the whole section; a ``sspql controller`` with a state
directory is started against it, killed with SIGKILL at a random moment, started again, and
so on; the last one is stopped with SIGTERM. Most kills land while it learns (a uniform
moment in the first :data:`KILL_WINDOW_S` after its first learning step), some during its
start-up and restore (a uniform moment before the previous run began to learn).

The ground truth of what was *acted on* comes from outside the controller: this process
listens (Zenoh, loopback) to the controller's :class:`~interfaces.messages.ControllerState`,
whose ``step`` counts the learning steps of that process and is published only after the
step's transition is journaled and the next command sent. So for each run, ``acted`` (the
highest step seen) transitions were acted on, and after the kill the journal must hold at
least that many new step rows (``lost`` = acted but not journaled, must be 0) and at most one
more (a transition journaled in the instant before its next action went out; more would be a
transition ``doubled``, must be 0). Also checked after every kill: the journals' numbering
(no gap, no number twice), that no journal needed a repair (a kill never damages one), and
that the next run restored exactly the journal's steps and episodes (from its log line).
One caveat: a state sample published just before the kill may never reach this process, so
``acted`` is a lower bound; an ``extra`` of 2 would then be reported as one doubled
transition although none was (it has not happened in the runs reported in the README).
"""

from __future__ import annotations

import re
import signal
import statistics
import threading
import time
from dataclasses import asdict, dataclass
from pathlib import Path
from typing import Any

import numpy as np
import zenoh

from controller.durable.journal import Journal
from controller.durable.repair import diagnose
from controller.durable.store import JOURNAL_NAME
from controller.learners import LEARNED_SUBTASKS
from interfaces.codec import MessageError, decode
from interfaces.keys import Keys
from interfaces.messages import ControllerState
from interfaces.session import ZenohConfig, loopback, open_session
from runtime.processes import free_port
from sim.launch import Child

KILL_WINDOW_S = 2.0
"""Kills while learning land uniformly within this long after the first learning step (s)."""

START_UP_SHARE = 0.2
"""Share of kills aimed at the start-up and restore instead."""

READY_TIMEOUT_S = 90.0
"""Longest wait for a controller to take its first learning step (s)."""

_RESTORED = re.compile(r"approach (\d+) steps / (\d+) episodes, turn (\d+) steps / (\d+) episodes")


class Observer:
    """The controller's state samples: the highest learning step of the current run."""

    def __init__(self) -> None:
        self._lock = threading.Lock()
        self.acted = 0
        self.learning = threading.Event()

    def new_run(self) -> None:
        """Forget the previous run (it is dead: nothing more comes from it)."""
        with self._lock:
            self.acted = 0
            self.learning.clear()

    def on_sample(self, sample: zenoh.Sample) -> None:
        """Zenoh callback: note the step of a valid state sample."""
        try:
            state = decode(sample.payload.to_bytes(), ControllerState)
        except MessageError:
            return
        with self._lock:
            self.acted = max(self.acted, state.step)
            if state.step >= 1:
                self.learning.set()


@dataclass
class Run:
    """One controller process: how it ended and what the journals say after it."""

    run: int
    killed: str
    """"learning", "start-up" or "stopped" (the last run, SIGTERM)."""
    resume_s: float | None
    """Start of the process to its first learning step (None: killed before it)."""
    acted: int
    journaled: int
    restored_ok: bool | None = None
    """The next run restored exactly the journal's counts (None: no next run)."""


def _journal_counts(state: Path) -> tuple[dict[str, tuple[int, int]], int]:
    """(steps, episodes) per learner, and the numbering faults (gaps or repeats)."""
    counts: dict[str, tuple[int, int]] = {}
    faults = 0
    for subtask in LEARNED_SUBTASKS:
        path = state / subtask / JOURNAL_NAME
        if not path.exists():
            counts[subtask] = (0, 0)
            continue
        with Journal(path, read_only=True) as journal:
            seqs = [r.seq for r in journal.records()]  # checksums verified on the way
            faults += sum(b != a + 1 for a, b in zip([0, *seqs], seqs, strict=False))
            counts[subtask] = journal.counts()
    return counts, faults


def _restored_counts(log: Path) -> dict[str, tuple[int, int]] | None:
    """What a controller logged it restored, None if it logged nothing yet."""
    match = _RESTORED.search(log.read_text(errors="replace")) if log.exists() else None
    if match is None:
        return None
    a_steps, a_episodes, t_steps, t_episodes = map(int, match.groups())
    return {"approach": (a_steps, a_episodes), "turn": (t_steps, t_episodes)}


def _controller(scratch: Path, run: int, endpoints: list[str], state: Path) -> Child:
    args = ["controller", *(arg for e in endpoints for arg in ("--connect", e)),
            "--state-dir", str(state), "--mode", "lockstep", "--seed", "0",
            "--max-episode-ticks", "3000", "--log-level", "INFO"]
    return Child(f"controller-{run}", args, scratch / f"controller-{run}.log")


def run(scratch: Path, quick: bool, rng: np.random.Generator) -> dict[str, Any]:
    """``kills`` SIGKILLs (3 quick, else 60) then one SIGTERM; the counts of the module
    docstring per run and in total."""
    kills = 3 if quick else 60
    state = scratch / "state"
    base_endpoint, own_endpoint = loopback(free_port()), loopback(free_port())
    base = Child("sim-base", ["sim-base", "--listen", base_endpoint, "--mode", "lockstep",
                              "--seed", "0", "--scenarios", "a,b"], scratch / "sim-base.log")
    observer = Observer()
    runs: list[Run] = []
    numbering_faults = 0
    controller: Child | None = None
    try:
        with open_session(ZenohConfig(listen=[own_endpoint])) as session:
            subscriber = session.declare_subscriber(Keys().controller_state, observer.on_sample)
            previous_start_up = 3.0
            for number in range(kills + 1):
                before, _ = _journal_counts(state)
                observer.new_run()
                started = time.monotonic()
                controller = _controller(scratch, number, [base_endpoint, own_endpoint], state)
                last = number == kills
                aim_start_up = not last and rng.random() < START_UP_SHARE
                kill_at = started + rng.uniform(0.0, previous_start_up) if aim_start_up else None
                resume_s = None
                while kill_at is None or time.monotonic() < kill_at:
                    if observer.learning.wait(0.05):
                        resume_s = time.monotonic() - started
                        break
                    if controller.exited() is not None or base.exited() is not None:
                        raise RuntimeError(f"a node exited:\n{controller.tail()}\n{base.tail()}")
                    if time.monotonic() - started > READY_TIMEOUT_S:
                        raise RuntimeError(f"no learning step within {READY_TIMEOUT_S:g} s:\n"
                                           f"{controller.tail()}")
                if resume_s is not None:
                    previous_start_up = resume_s
                    time.sleep(rng.uniform(0.0, KILL_WINDOW_S))  # the random moment itself
                if last:
                    code = controller.stop()  # SIGTERM: the clean path
                    if code != 0:
                        raise RuntimeError(f"the last controller exited {code}")
                else:
                    controller.process.send_signal(signal.SIGKILL)
                    controller.stop()
                after, faults = _journal_counts(state)
                numbering_faults += faults
                journaled = sum(after[s][0] - before[s][0] for s in LEARNED_SUBTASKS)
                kind = "stopped" if last else "learning" if resume_s is not None else "start-up"
                runs.append(Run(number, kind, resume_s, observer.acted, journaled))
                if runs[:-1]:
                    restored = _restored_counts(scratch / f"controller-{number}.log")
                    runs[-2].restored_ok = None if restored is None else restored == before
            subscriber.undeclare()
    finally:
        if controller is not None:
            controller.stop()  # already ended unless an error cut the run short
        base.stop()
    repairs = sum(diagnose(state / s / JOURNAL_NAME, 0) is not None for s in LEARNED_SUBTASKS)
    return _totals(runs, numbering_faults, repairs)


def _totals(runs: list[Run], numbering_faults: int, repairs: int) -> dict[str, Any]:
    extra = [r.journaled - r.acted for r in runs]
    resumes = [r.resume_s for r in runs if r.resume_s is not None]
    return {
        "kills": sum(r.killed != "stopped" for r in runs),
        "kills_while_learning": sum(r.killed == "learning" for r in runs),
        "kills_during_start_up": sum(r.killed == "start-up" for r in runs),
        "transitions_journaled": sum(r.journaled for r in runs),
        "transitions_acted_on_seen": sum(r.acted for r in runs),
        "lost": sum(max(0, -e) for e in extra),
        "doubled": sum(max(0, e - 1) for e in extra),
        "journaled_not_yet_acted": sum(e == 1 for e in extra),
        "restore_mismatches": sum(r.restored_ok is False for r in runs),
        "numbering_faults": numbering_faults,
        "journals_needing_repair": repairs,
        "resume_s_median": statistics.median(resumes) if resumes else None,
        "resume_s_max": max(resumes) if resumes else None,
        "runs": [asdict(r) for r in runs],
    }


def table(results: dict[str, Any]) -> str:
    """The kill section as readable lines."""
    resume = ("" if results["resume_s_median"] is None else
              f"; start to first learning step median {results['resume_s_median']:.1f} s, "
              f"max {results['resume_s_max']:.1f} s")
    return "\n".join([
        f"controller SIGKILLed {results['kills']} times ({results['kills_while_learning']} while "
        f"learning, {results['kills_during_start_up']} during start-up/restore), then stopped"
        + resume,
        f"  transitions journaled {results['transitions_journaled']}, acted on (seen from "
        f"outside) {results['transitions_acted_on_seen']}; journaled in the instant before "
        f"acting: {results['journaled_not_yet_acted']}",
        f"  lost {results['lost']}, doubled {results['doubled']}, restore mismatches "
        f"{results['restore_mismatches']}, numbering faults {results['numbering_faults']}, "
        f"journals needing repair {results['journals_needing_repair']}  (all must be 0)",
    ])
