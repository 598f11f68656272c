"""A stop during FFCx's compilation leaves the JIT cache usable.

FFCx claims a module with ``<module>.c`` and marks it built with ``<module>.c.cached``; a
compilation stopped by a signal leaves the first without the second unless the command
marks it failed, and a later run then waits 10 s for it and fails with a TimeoutError.
Expected values: the cache's files as FFCx names them, and a second run in the same cache
that completes.
"""
from __future__ import annotations

import pytest
import os
import signal
import subprocess
import sys
import time
from pathlib import Path

from conftest import reaped
from needle_dolfinx.compat import STALE_JIT_S, release_stale_jit, release_unfinished_jit

#: every test here starts processes or runs a scene end to end (seconds each)
pytestmark = pytest.mark.slow

CLI = [sys.executable, "-m", "needle_dolfinx"]


def test_only_the_unfinished_modules_of_this_process_are_marked_failed(tmp_path):
    since = time.time()
    (tmp_path / "built.c").write_text("x")
    (tmp_path / "built.c.cached").write_text("")
    (tmp_path / "older.c").write_text("x")
    old = since - 3600
    os.utime(tmp_path / "older.c", (old, old))
    (tmp_path / "stopped.c").write_text("x")
    done = release_unfinished_jit(since, tmp_path)
    assert [p.name for p in done] == ["stopped.c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["built.c", "built.c.cached", "older.c",
                                                          "stopped.c.failed"]


def test_a_claim_this_process_still_holds_is_released_at_a_stop(tmp_path):
    """A stop that lands before the compilation lets go of its owner's lock: the claim is
    this process's own, so it is marked failed (not left as a live compiler's)."""
    import fcntl
    from needle_dolfinx import compat
    since = time.time()
    (tmp_path / "mine.c").write_text("x")
    fd = os.open(tmp_path / "mine.c.owner", os.O_RDWR | os.O_CREAT, 0o644)
    fcntl.flock(fd, fcntl.LOCK_EX | fcntl.LOCK_NB)
    compat._JIT_CLAIMS["mine"] = fd
    try:
        done = release_unfinished_jit(since, tmp_path)
    finally:
        if compat._JIT_CLAIMS.pop("mine", None) is not None:
            os.close(fd)
    assert [p.name for p in done] == ["mine.c"]
    assert (tmp_path / "mine.c.failed").exists() and not (tmp_path / "mine.c").exists()


def test_only_claims_older_than_the_limit_and_never_built_are_orphans(tmp_path):
    now = time.time()
    for name, age, built in [("orphan", STALE_JIT_S + 60, False), ("young", STALE_JIT_S - 60, False),
                             ("old_built", 10 * STALE_JIT_S, True)]:
        c = tmp_path / f"{name}.c"
        c.write_text("x")
        if built:
            (tmp_path / f"{name}.c.cached").write_text("")
        os.utime(c, (now - age, now - age))
    done = release_stale_jit(cache_dir=tmp_path)
    assert [p.name for p in done] == ["orphan.c"]
    assert sorted(p.name for p in tmp_path.iterdir()) == ["old_built.c", "old_built.c.cached",
                                                          "orphan.c.failed", "young.c"]


def unfinished(cache: Path) -> list[Path]:
    return [c for c in cache.glob("fenics/*.c") if not c.with_suffix(".c.cached").exists()]


def test_a_stop_inside_the_first_compilation_then_a_run_in_the_same_cache(tmp_path):
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    cmd = CLI + ["run", "fast.toml", "--set", "time.t_end=0.02", "--set", "output.figures=false"]
    with reaped(subprocess.Popen(cmd + ["--out", "a"], cwd=tmp_path, env=env, text=True,
                                 stdout=subprocess.PIPE, stderr=subprocess.PIPE)) as p:
        t0 = time.monotonic()
        while not unfinished(tmp_path / "cache"):  # a module claimed, its compiler running
            assert p.poll() is None, p.communicate()
            assert time.monotonic() - t0 < 120, "no compilation seen"
            time.sleep(0.005)
        p.send_signal(signal.SIGINT)
        out, err = p.communicate(timeout=60)
    assert p.returncode == 130, (out, err)
    assert not unfinished(tmp_path / "cache"), list((tmp_path / "cache" / "fenics").iterdir())
    assert list((tmp_path / "cache" / "fenics").glob("*.c.failed"))
    r = subprocess.run(cmd + ["--out", "b"], cwd=tmp_path, env=env, text=True, capture_output=True,
                       timeout=240)
    assert r.returncode == 0 and "timed out" not in r.stderr, r.stderr


def test_repeated_main_calls_keep_no_threads_fds_or_handlers():
    # a program that calls the command line's main() many times (a notebook, a batch
    # script): each call's stop watcher ends with it, its pipe closed, the handlers back
    import threading

    from needle_dolfinx import cli

    def watchers():
        return sum(t.name == "needle-stop-watch" for t in threading.enumerate())
    before = (len(os.listdir("/proc/self/fd")), signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT))
    for _ in range(20):
        assert cli.main(["run", "--no-such-option"]) == cli.EXIT_USAGE
    assert watchers() == 0
    after = (len(os.listdir("/proc/self/fd")), signal.getsignal(signal.SIGTERM), signal.getsignal(signal.SIGINT))
    assert after == before


def test_a_run_finds_an_old_orphaned_module_and_compiles_it_afresh(tmp_path):
    """A module claimed long ago and never built (its claimant stopped by another program,
    or by a version that did not release it): FFCx alone waits 10 s and raises TimeoutError."""
    env = {**os.environ, "XDG_CACHE_HOME": str(tmp_path / "cache")}
    cmd = CLI + ["run", "fast.toml", "--set", "time.t_end=0.02", "--set", "output.figures=false", "--quiet"]
    r = subprocess.run(cmd + ["--out", "a"], cwd=tmp_path, env=env, text=True, capture_output=True, timeout=240)
    assert r.returncode == 0, r.stderr
    cache = tmp_path / "cache" / "fenics"
    c = sorted(cache.glob("*.c"))[0]  # one of the modules the run needs, made an orphan
    for built in cache.glob(c.stem + ".*"):
        if built != c:
            built.unlink()
    old = time.time() - STALE_JIT_S - 60
    os.utime(c, (old, old))
    r = subprocess.run(cmd + ["--out", "b"], cwd=tmp_path, env=env, text=True, capture_output=True, timeout=240)
    assert r.returncode == 0 and "timed out" not in r.stderr, r.stderr
    assert c.name in r.stderr and "marked failed" in r.stderr, r.stderr
    assert c.with_suffix(".c.cached").exists()
