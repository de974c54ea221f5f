import os
import signal
import sys
import tomllib
from pathlib import Path

import pytest

# Offscreen rendering, if a test renders, must not need a display.
os.environ.setdefault("MUJOCO_GL", "egl")

BLAS_THREADS = "1"
"""The BLAS pool size of the suite's processes (every pytest worker and every process a test
starts, through the environment; a caller's own OPENBLAS_NUM_THREADS wins).

OpenBLAS's helper threads spin while they wait for work. Beside other runnable processes
(the suite's other workers, a loaded machine) that spinning takes the cores from the work:
tests/test_impc.py, test_dob_mpc.py and test_lqi.py in one pytest, the two pools side by side
at a load of 11 on 2 cores, cost 24.8 s of CPU and 86 s of wall time with the default pool of
2 threads, 9.1 s and 60 s with one. Nothing the tests check depends on the
pool size: every run (``run_controller``) already limits it to one thread, as a Dask worker
has, and the test that compares the two (tests/test_sweep.py) gives its in-process side a
pool of two threads again. ``benchmarks.run`` measures the default pool in its own process
(tests/test_benchmarks.py starts it without this variable)."""
os.environ.setdefault("OPENBLAS_NUM_THREADS", BLAS_THREADS)


def _limit_loaded_blas() -> None:
    """Limit the BLAS pools already loaded here (a plugin may have imported numpy before this
    file, and OpenBLAS reads OPENBLAS_NUM_THREADS only when it is loaded)."""
    from threadpoolctl import threadpool_limits

    threadpool_limits(limits=int(os.environ["OPENBLAS_NUM_THREADS"]), user_api="blas")


_limit_loaded_blas()


def _take_ctrl_c_again() -> None:
    """Undo an inherited "ignore SIGINT" before any worker or test process starts.

    A shell without job control starts a background command (``make test &``, a CI runner's
    job) with SIGINT ignored, and exec keeps that disposition for every process below it: the
    ``trms`` processes the tests interrupt would then never see their Ctrl-C, and the tests of
    what Ctrl-C does (tests/test_view_web.py, test_outputs.py, test_failures.py) would wait for
    their hang bound and fail. A user's Ctrl-C at a terminal always arrives, which is what those
    tests stand for; a handler set here is reset to the default in every child by exec.
    """
    if signal.getsignal(signal.SIGINT) is signal.SIG_IGN:
        signal.signal(signal.SIGINT, signal.default_int_handler)


_take_ctrl_c_again()


def pytest_configure(config: pytest.Config) -> None:
    config.addinivalue_line(
        "markers",
        "system_component(name): the test needs a system component (tests/support/components.py);"
        " it skips with how to get it, and on CI (CI set) that skip is a failure",
    )


WORKERS_PER_CPU = 2
"""pytest-xdist workers per CPU under ``-n auto`` (``make test``).

The suite is CPU-bound, so on a quiet machine a second worker per core changes its wall time
little; it costs one more collection (about 9 s of CPU) and one more interpreter's memory per
worker. On a loaded machine the scheduler shares the cores among runnable processes, so W
workers beside N busy processes on C cores get C * W / (W + N) cores: at C = 2, N = 8, two
workers get 0.4 of a core, four get 0.67 (docs/testing.md works it through).
"""


@pytest.hookimpl(optionalhook=True)  # a hook of xdist: a run without it (-p no:xdist) too
def pytest_xdist_auto_num_workers(config: pytest.Config) -> int | None:
    """``-n auto``: :data:`WORKERS_PER_CPU` per usable CPU (PYTEST_XDIST_AUTO_NUM_WORKERS wins)."""
    if os.environ.get("PYTEST_XDIST_AUTO_NUM_WORKERS"):
        return None  # xdist's own hook reads it
    return WORKERS_PER_CPU * len(os.sched_getaffinity(0))


@pytest.hookimpl(wrapper=True)
def pytest_runtest_makereport(item: pytest.Item, call: pytest.CallInfo):
    """On CI, a skip of a test that needs a system component fails: .ci/run installs them."""
    report = yield
    marker = item.get_closest_marker("system_component")
    if marker is not None and report.skipped and os.environ.get("CI"):
        reason = report.longrepr[-1] if isinstance(report.longrepr, tuple) else report.longrepr
        report.outcome = "failed"
        report.longrepr = (
            f"CI is set, so this skip is a failure: .ci/run must install "
            f"{marker.args[0]} ({reason})"
        )
    return report


EXAMPLE = Path(__file__).resolve().parent.parent / "docs" / "examples" / "pd_controller"
"""The docs' third-party controller package (a PD law registered through an entry point)."""


@pytest.fixture()
def installed_example(tmp_path, monkeypatch):
    """Install the docs' third-party example the way pip exposes it: a dist-info folder."""
    from trms_sim.controller import registry

    meta = tomllib.loads((EXAMPLE / "pyproject.toml").read_text())
    eps = meta["project"]["entry-points"]["trms_sim.controllers"]
    site = tmp_path / "site"
    info = site / "trms_pd_controller-0.1.0.dist-info"
    info.mkdir(parents=True)
    (info / "METADATA").write_text(
        "Metadata-Version: 2.1\nName: trms-pd-controller\nVersion: 0.1.0\n"
    )
    (info / "entry_points.txt").write_text(
        "[trms_sim.controllers]\n" + "".join(f"{k} = {v}\n" for k, v in eps.items())
    )
    (site / "pd_controller.py").write_text((EXAMPLE / "pd_controller.py").read_text())
    monkeypatch.syspath_prepend(str(site))
    registry.cache_clear()
    yield
    registry.cache_clear()
    sys.modules.pop("pd_controller", None)
