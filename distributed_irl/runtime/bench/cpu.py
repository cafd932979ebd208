"""What each process of a training costs in CPU: cores used by the SAC learner, the workers, the reward learner,
the replay, the driver and Ray's own processes, read from /proc (Linux) while a benchmark run trains."""

from __future__ import annotations

import os
import threading
import time
from collections.abc import Callable
from pathlib import Path

ROLES = {
    "ray::_SACLearner": "sac_learner",
    "ray::_RolloutWorker": "rollout_workers",
    "ray::_RewardLearner": "reward_learner",
    "ray::ReplayBuffer": "replay",
}
"""Ray's process titles (`ray::<actor class>`) and the role each is reported as; any other process started for
the run is `ray_system` (raylet, GCS, idle workers), and this process is `driver`."""


def _stat(pid: int) -> tuple[int, float] | None:
    """(parent pid, user + system CPU seconds) of a process, None if it is gone."""
    try:
        text = Path(f"/proc/{pid}/stat").read_text()
    except OSError:
        return None
    fields = text[text.rindex(")") + 2 :].split()  # the command name in parentheses may hold spaces
    ticks = os.sysconf("SC_CLK_TCK")
    return int(fields[1]), (int(fields[11]) + int(fields[12])) / ticks


def _title(pid: int) -> str:
    try:
        return Path(f"/proc/{pid}/cmdline").read_bytes().split(b"\0")[0].decode(errors="replace")
    except OSError:
        return ""


def role_of(title: str) -> str:
    """The role of a process of the run from its title (`ROLES`)."""
    for prefix, role in ROLES.items():
        if title.startswith(prefix):
            return role
    return "ray_system"


def cpu_by_role(root: int | None = None) -> dict[str, float]:
    """CPU seconds used so far by `root` (this process by default) and each of its descendants, summed by role.

    A process that ended before the call is not counted: read it twice, while the processes live, and take
    the difference (`CpuMeter`)."""
    root = os.getpid() if root is None else root
    parents: dict[int, int] = {}
    used: dict[int, float] = {}
    for entry in Path("/proc").iterdir():
        if entry.name.isdigit() and (stat := _stat(int(entry.name))) is not None:
            parents[int(entry.name)], used[int(entry.name)] = stat
    totals: dict[str, float] = {}
    for pid, seconds in used.items():
        ancestor = pid
        while ancestor not in (root, 0, 1) and ancestor in parents:
            ancestor = parents[ancestor]
        if ancestor != root:
            continue
        role = "driver" if pid == root else role_of(_title(pid))
        totals[role] = totals.get(role, 0.0) + seconds
    return totals


class CpuMeter:
    """Samples `cpu_by_role` in a thread from the moment `started()` first says True to the last sample while it
    keeps saying so; `cores()` is then each role's CPU seconds per wall second over that window."""

    def __init__(self, started: Callable[[], bool], every_s: float = 0.5) -> None:
        self.started = started
        self.every_s = every_s
        self.first: tuple[float, dict[str, float]] | None = None
        self.last: tuple[float, dict[str, float]] | None = None
        self._stop = threading.Event()
        self._thread = threading.Thread(target=self._run, daemon=True)

    def __enter__(self) -> CpuMeter:
        if Path("/proc/self/stat").exists():  # elsewhere (not Linux) nothing is measured
            self._thread.start()
        return self

    def __exit__(self, *exc: object) -> None:
        self._stop.set()
        if self._thread.is_alive():
            self._thread.join()

    def _run(self) -> None:
        while not self._stop.wait(self.every_s):
            if not self.started():
                continue
            began = time.perf_counter()
            used = cpu_by_role()
            sample = ((began + time.perf_counter()) / 2, used)  # the scan of /proc takes a while: its midpoint
            if self.first is None:
                self.first = sample
            self.last = sample

    def cores(self) -> dict[str, float] | None:
        """Cores used by each role (and `total`) between the first and the last sample; None if fewer than two."""
        if self.first is None or self.last is None or self.last[0] <= self.first[0]:
            return None
        (t0, before), (t1, after) = self.first, self.last
        cores = {role: (after[role] - before.get(role, 0.0)) / (t1 - t0) for role in after}
        cores = {role: round(max(value, 0.0), 3) for role, value in sorted(cores.items())}
        return {**cores, "total": round(sum(cores.values()), 3)}
