"""Shared pytest fixtures and per-test ROS 2 isolation.

Every test runs with its own ``ROS_DOMAIN_ID`` (1..101, never the same as the
previous test's) and with discovery limited to this machine
(``ROS_AUTOMATIC_DISCOVERY_RANGE=LOCALHOST``), so DDS traffic of one test (or of
a ROS system the developer has running) cannot leak into another.
``ROS_LOCALHOST_ONLY`` (deprecated in Jazzy, conflicts with the range setting)
and ``ROS_STATIC_PEERS`` are removed. The settings are applied to ``os.environ``
with ``monkeypatch``: in-process ``rclpy.init()`` sees them, and ``ros_env``
hands a copy to subprocesses.

A domain ID is claimed machine-wide for the test's duration (an flock on
``$TMPDIR/aeroelastic_twin_ros_domains/<id>.lock``): other pytest runs on the same
machine (other engineers, CI jobs) skip a claimed ID, so two concurrent tests never
share a domain (with LOCALHOST discovery they would see each other's topics).
"""
from __future__ import annotations

import fcntl
import os
import random
import tempfile
from collections.abc import Iterator
from pathlib import Path

import pytest

try:  # property tests: the same examples on every run unless asked to explore
    from hypothesis import settings as _hypothesis_settings

    # "repeatable" (default): a CI run cannot fail on an example the last run never drew;
    # HYPOTHESIS_PROFILE=explore draws new examples each run (hunting for counterexamples).
    _hypothesis_settings.register_profile("repeatable", derandomize=True, print_blob=True)
    _hypothesis_settings.register_profile("explore", print_blob=True)
    _hypothesis_settings.load_profile(os.environ.get("HYPOTHESIS_PROFILE", "repeatable"))
except ImportError:  # hypothesis is pinned in requirements.txt; without it the property tests cannot import
    pass

#: Domain IDs handed out to tests: 1..101 keeps every Fast DDS port in range.
DOMAIN_ID_RANGE = range(1, 102)

REPO_ROOT = Path(__file__).resolve().parent.parent


def _domain_ids() -> Iterator[int]:
    """Yield domain IDs forever, in shuffled rounds, never one twice in a row."""
    rng = random.Random()  # seeded from OS entropy: parallel runs differ
    previous = None
    while True:
        ids = list(DOMAIN_ID_RANGE)
        rng.shuffle(ids)
        if ids[0] == previous:
            ids.append(ids.pop(0))
        yield from ids
        previous = ids[-1]


_DOMAIN_IDS = _domain_ids()


_LOCK_DIR = Path(tempfile.gettempdir()) / "aeroelastic_twin_ros_domains"


def _claim_domain_id():
    """The next domain ID no other process on this machine holds, and its held lock file.

    The lock is an flock: the kernel drops it when the file is closed or the process dies,
    so a crashed run never leaves an ID claimed."""
    _LOCK_DIR.mkdir(parents=True, exist_ok=True)
    for _ in range(3 * len(DOMAIN_ID_RANGE)):
        domain_id = next(_DOMAIN_IDS)
        f = open(_LOCK_DIR / f"{domain_id}.lock", "a")  # noqa: SIM115 - held until the test ends
        try:
            fcntl.flock(f, fcntl.LOCK_EX | fcntl.LOCK_NB)
        except BlockingIOError:
            f.close()
            continue
        return domain_id, f
    raise RuntimeError(f"every ROS_DOMAIN_ID in {DOMAIN_ID_RANGE} is claimed by another test run "
                       f"on this machine (locks in {_LOCK_DIR})")


@pytest.fixture(autouse=True)
def ros_domain_id(monkeypatch: pytest.MonkeyPatch) -> Iterator[int]:
    """The ROS_DOMAIN_ID of this test, claimed machine-wide until the test's processes are
    gone (no_leftover_processes tears down first); also isolates DDS discovery to localhost."""
    domain_id, lock = _claim_domain_id()
    monkeypatch.setenv("ROS_DOMAIN_ID", str(domain_id))
    monkeypatch.setenv("ROS_AUTOMATIC_DISCOVERY_RANGE", "LOCALHOST")
    monkeypatch.delenv("ROS_LOCALHOST_ONLY", raising=False)
    monkeypatch.delenv("ROS_STATIC_PEERS", raising=False)
    try:
        yield domain_id
    finally:
        lock.close()


@pytest.fixture
def ros_env(ros_domain_id: int) -> dict[str, str]:
    """A copy of ``os.environ`` with this test's ROS settings, for subprocesses."""
    env = dict(os.environ)
    assert env["ROS_DOMAIN_ID"] == str(ros_domain_id)
    return env


@pytest.fixture(scope="session")
def repo_root() -> Path:
    """The repository (source tree) root."""
    return REPO_ROOT


@pytest.fixture(scope="session")
def bristol_dir() -> Path:
    """Measured data of the Bristol flutter rig, vendored in ``data/bristol-flutter-rig`` (MIT)."""
    from aeroelastic_twin.resources import data_path

    return data_path("bristol-flutter-rig")


def _descendants(pid: int) -> list[int]:
    """PIDs of the processes below ``pid`` (children first), from /proc."""
    parent: dict[int, int] = {}
    for d in Path("/proc").iterdir():
        if d.name.isdigit():
            try:
                parent[int(d.name)] = int((d / "stat").read_text().rsplit(")", 1)[1].split()[1])
            except (OSError, ValueError, IndexError):
                continue
    out, frontier = [], [pid]
    while frontier:
        kids = [c for c, p in parent.items() if p in frontier]
        out += kids
        frontier = kids
    return out


def _is_multiprocessing_helper(pid: int) -> bool:
    """multiprocessing's resource tracker / fork server live for the whole run on purpose."""
    try:
        return b"multiprocessing" in Path(f"/proc/{pid}/cmdline").read_bytes()
    except OSError:
        return True


@pytest.fixture(autouse=True)
def no_leftover_processes(ros_domain_id):  # after ros_domain_id: its claim outlives the nodes
    """After each test, end any process it started and left running (a node whose test
    failed before stopping it): a leftover would load the 2 cores for the rest of the run
    and make later timing-sensitive tests fail."""
    yield
    import signal
    import time

    left = [pid for pid in _descendants(os.getpid()) if not _is_multiprocessing_helper(pid)]
    for pid in left:
        try:
            os.kill(pid, signal.SIGKILL)
        except ProcessLookupError:
            pass
    for pid in left:  # reap our direct children
        try:
            os.waitpid(pid, os.WNOHANG)
        except ChildProcessError:
            pass
    if left:
        time.sleep(0.1)

