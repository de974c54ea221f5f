"""The Gymnasium env's step overhead against the bare plant.

Usage, from the repository root::

    python -m benchmarks.bench_env                       # prints the table
    python -m benchmarks.bench_env --out benchmarks/results/bench_env.json
    python -m benchmarks.bench_env --vector-out benchmarks/results/bench_env_vector.json

Per control period (one physics step, the paper's setting, and five), three ways to advance
the same plant of ``experiments/paper_step.toml`` under a constant input:

* ``plant``: ``Plant.step(u)`` for each physics step, then ``Plant.measure()``: the least any
  loop does (the floor);
* ``env``: ``TRMSEnv.step(u)`` (the same, plus the reward, the divergence checks and the
  observation);
* ``env_wrapped``: the same through ``gymnasium.make``, i.e. with Gymnasium's default wrappers
  (order enforcing, passive environment checker).

Repeats are interleaved so that drifting machine load spreads over all three; the medians of
the per-period times are reported, and the overhead is env − plant.

Also, side by side in the same run: ``TRMSEnv.reset()`` against the model's own reset
(``Plant.reset()`` to the keyframe, and ``Plant.reset(x0, seed)``, the call the env makes) and
against Gymnasium's ``InvertedPendulum-v5`` reset; and the env steps per second of vector envs
of 64 copies, interleaved: the TRMS's native vector env (``TRMSVectorEnv``, what
``gymnasium.make_vec("trms_sim/TRMS-v0", 64)`` gives: one ``mujoco.rollout`` call per step),
Gymnasium's ``SyncVectorEnv`` of 64 single TRMS envs (``vectorization_mode="sync"``), both at
the default 10 ms step (10 physics steps), and Gymnasium's own MuJoCo envs as
``gymnasium.make_vec`` makes them: ``InvertedPendulum-v5`` (2 physics steps per env step)
and ``HalfCheetah-v5`` (5). ``--vector-out`` runs only this comparison and writes it for
docs/performance.md (``python -m benchmarks.run --from-json ...`` copies it in).
Gymnasium's MuJoCo envs import ``imageio`` for rendering only; where it is missing a stand-in
module lets them load (nothing here renders).
"""

from __future__ import annotations

import argparse
import json
import platform
import statistics
import sys
import time
from collections.abc import Callable
from pathlib import Path
from typing import TYPE_CHECKING, Any

import numpy as np

from benchmarks.common import ROOT, Log, Settings

if TYPE_CHECKING:  # gymnasium is the optional gym extra: imported where it is used
    import gymnasium as gym

    from trms_sim.envs import TRMSEnv


def _plant_periods(env: TRMSEnv, steps: int, period: int, u: np.ndarray) -> float:
    plant = env.plant
    plant.reset(x0=env.x0)
    t0 = time.perf_counter()
    for _ in range(steps):
        for _ in range(period):
            plant.step(u)
        plant.measure()
    return (time.perf_counter() - t0) / steps


def _env_periods(env: gym.Env[Any, Any], steps: int, u: np.ndarray) -> float:
    env.reset(seed=0)
    step = env.step
    t0 = time.perf_counter()
    for _ in range(steps):
        step(u)
    return (time.perf_counter() - t0) / steps


def run(steps: int = 2000, repeats: int = 7) -> dict:
    """Return per-period medians [s] and the env's overhead for periods of 1 and 5 steps."""
    import gymnasium as gym

    from trms_sim.envs import ENV_ID, TRMSEnv
    from trms_sim.params import TABLE1

    config = ROOT / "experiments" / "paper_step.toml"
    p = TABLE1
    # The tail thrust that balances gravity at x2 = 0: the beam stays near rest.
    u = np.array([0.0, p.M * p.g * p.l_c / p.arm2])
    out: dict[str, Any] = {
        "steps": steps,
        "repeats": repeats,
        "python": platform.python_version(),
        "periods": [],
    }
    for period in (1, 5):
        dt = 0.001  # paper_step.toml's physics step [s]
        # An episode one period longer than the timed part, so none ends inside it.
        over = [
            f"run.control_period_s={period * dt!r}",
            f"run.duration_s={(steps + 1) * period * dt!r}",
            # Checked every step as always, but a slow drift must not end the episode.
            "run.max_abs_x2_rad=1e3",
            "run.max_abs_rate_rad_s=1e6",
        ]
        env = TRMSEnv(config, overrides=over)
        wrapped = gym.make(ENV_ID, config=str(config), overrides=over)
        times: dict[str, list[float]] = {"plant": [], "env": [], "env_wrapped": []}
        for _ in range(repeats):
            times["plant"].append(_plant_periods(env, steps, period, u))
            times["env"].append(_env_periods(env, steps, u))
            times["env_wrapped"].append(_env_periods(wrapped, steps, u))
        med = {k: statistics.median(v) for k, v in times.items()}
        out["periods"].append(
            {
                "control_period_steps": period,
                "median_s": med,
                "min_s": {k: min(v) for k, v in times.items()},
                "overhead_s": med["env"] - med["plant"],
                "overhead_wrapped_s": med["env_wrapped"] - med["plant"],
            }
        )
    return out


def _median_call_s(
    f: Any, calls: int, repeats: int, clock: Callable[[], float] = time.perf_counter
) -> float:
    """Return the median over ``repeats`` of the mean time of ``calls`` calls of f [s]."""
    times: list[float] = []
    for _ in range(repeats):
        t0 = clock()
        for _ in range(calls):
            f()
        times.append((clock() - t0) / calls)
    return statistics.median(times)


def _gymnasium_mujoco() -> bool:
    """Make Gymnasium's MuJoCo envs importable without imageio (their renderer's only)."""
    import importlib.util
    import types

    if "imageio" not in sys.modules and importlib.util.find_spec("imageio") is None:
        sys.modules.setdefault("imageio", types.ModuleType("imageio"))
    try:
        import gymnasium as gym

        gym.make("InvertedPendulum-v5").close()
    except Exception:  # noqa: BLE001 - any missing piece means: no peer to compare with
        return False
    return True


def _reset_times(calls: int, repeats: int) -> dict[str, float]:
    """Return the median reset times [s]: the env, the model's own reset both ways, a peer.

    Interleaved: each repeat times ``calls`` calls of each in turn, so drifting load spreads
    over all of them. Timed in the calling thread's CPU time (``time.thread_time``): a reset
    runs on that thread alone, and on a shared, loaded machine the wall time of a sub-0.1 ms
    call mostly counts the time spent waiting for a core.
    """
    import gymnasium as gym

    from trms_sim.envs import TRMSEnv

    env = TRMSEnv(ROOT / "experiments" / "paper_step.toml")
    env.reset(seed=0)
    plant, x0, seed = env.plant, env.x0, env._measurement_seed()
    calls_of: dict[str, Any] = {
        "env": env.reset,
        "plant_reset": plant.reset,
        # The call the env makes: the config's initial state and the episode's noise seed.
        "plant_reset_x0": lambda: plant.reset(x0=x0, seed=seed),
    }
    if _gymnasium_mujoco():
        peer = gym.make("InvertedPendulum-v5").unwrapped
        peer.reset(seed=0)
        calls_of["inverted_pendulum"] = peer.reset
    times: dict[str, list[float]] = {n: [] for n in calls_of}
    for _ in range(repeats):
        for name, f in calls_of.items():
            times[name].append(_median_call_s(f, calls, 1, time.thread_time))
    return {n: statistics.median(t) for n, t in times.items()}


# name: (Gymnasium id, make_vec keywords, action size)
_OVER = ["run.max_abs_x2_rad=1e3", "run.max_abs_rate_rad_s=1e6"]  # no TRMS episode ends
VECTOR_ENVS: dict[str, tuple[str, dict[str, Any], int]] = {
    "trms_native": ("trms_sim/TRMS-v0", {"vectorization_mode": "vector_entry_point"}, 2),
    "trms_sync": ("trms_sim/TRMS-v0", {"vectorization_mode": "sync"}, 2),
    "inverted_pendulum": ("InvertedPendulum-v5", {}, 1),
    "half_cheetah": ("HalfCheetah-v5", {}, 6),
}
"""The vector envs timed side by side: the TRMS native and as Gymnasium's SyncVectorEnv of
single envs, and Gymnasium's own MuJoCo envs as ``gymnasium.make_vec`` makes them."""


def run_vector(k: int = 64, steps: int = 100, repeats: int = 5) -> dict[str, Any]:
    """Return the env steps per second of K-copy vector envs, timed interleaved in one run.

    Each repeat steps every vector env ``steps`` times under zero actions, one env after the
    other, so that drifting load spreads over all; the median repeat is reported.
    """
    import gymnasium as gym

    import trms_sim.envs  # noqa: F401 - registers the TRMS ids

    peers = _gymnasium_mujoco()
    names = [n for n in VECTOR_ENVS if n.startswith("trms") or peers]
    vecs, acts = {}, {}
    for name in names:
        env_id, kwargs, dim = VECTOR_ENVS[name]
        extra: dict[str, Any] = {"overrides": _OVER} if name.startswith("trms") else {}
        vecs[name] = gym.make_vec(env_id, k, **kwargs, **extra)
        vecs[name].reset(seed=0)
        acts[name] = np.zeros((k, dim), dtype=np.float32)
    calls = {n: (lambda vec=vecs[n], a=acts[n]: vec.step(a)) for n in names}
    # The floor: the native env's own rollout call alone, the physics of one env step of all K.
    calls["trms_rollout_floor"] = _rollout_call(vecs["trms_native"].unwrapped)
    times: dict[str, list[float]] = {n: [] for n in calls}
    for _ in range(repeats):
        for name, f in calls.items():
            times[name].append(_median_call_s(f, steps, 1))
    for vec in vecs.values():
        vec.close()
    per = {n: statistics.median(t) for n, t in times.items()}
    return {
        "num_envs": k,
        "steps": steps,
        "repeats": repeats,
        "steps_per_s": {n: k / v for n, v in per.items()},
        "envs": {n: {"id": VECTOR_ENVS[n][0], **VECTOR_ENVS[n][1]} for n in names},
    }


def _rollout_call(env: Any) -> Any:
    """Return a call of ``mujoco.rollout`` alone as the native env makes it per env step."""
    from trms_sim.lockstep import rollout_steps

    state = env.STATE.copy()  # the same start every call: no drift away from rest
    return lambda: rollout_steps(env.pool, env._models, state, env._CTRL, env._S, env._D)


def run_reset_and_vector(calls: int = 200, repeats: int = 5, k: int = 64, steps: int = 100) -> dict:
    """Return reset times [s] and K-copy vector-env steps per second, with their peers."""
    vec = run_vector(k, steps, repeats)
    sps = vec["steps_per_s"]
    return {
        "reset_s": _reset_times(calls, repeats),
        "vector": {
            "num_envs": k,
            "steps": steps,
            "trms_steps_per_s": sps["trms_sync"],
            "trms_native_steps_per_s": sps["trms_native"],
            **{f"{n}_steps_per_s": v for n, v in sps.items() if not n.startswith("trms")},
        },
    }


def run_vector_doc(k: int, steps: int, repeats: int, calls: int) -> dict[str, Any]:
    """Return the standalone vector-env and reset benchmark, with its machine and load."""
    import os

    from benchmarks.common import environment

    load0 = list(os.getloadavg())
    doc: dict[str, Any] = {
        "machine": environment("python -m benchmarks.bench_env --vector-out ..."),
        "reset_s": _reset_times(calls, repeats),
        "reset_calls": calls,
        "reset_clock": "thread_time",
        "vector": run_vector(k, steps, repeats),
    }
    doc["machine"]["load_average_start"] = load0
    doc["machine"]["load_average_end"] = list(os.getloadavg())
    return doc


def run_env(settings: Settings, log: Log) -> dict:
    """The ``make bench`` section: :func:`run` at the run's repeats (quick: 200 steps, 1 repeat).

    Skipped, and said so, where Gymnasium (the ``gym`` extra) is not installed.
    """
    try:
        import gymnasium  # noqa: F401
    except ImportError:
        return {"skipped": "needs the gym extra: pip install -e '.[gym]'"}
    steps = 200 if settings.quick else 2000
    log(f"env: {steps} steps x {settings.repeats} repeats, periods 1 and 5")
    out = run(steps, settings.repeats)
    log("env: reset and a sync vector env, beside Gymnasium's InvertedPendulum-v5")
    # Quick: 8 copies, not 64 (each copy is a model of its own to build; the calls are the same).
    out["reset_and_vector"] = run_reset_and_vector(
        50 if settings.quick else 200,
        settings.repeats,
        k=8 if settings.quick else 64,
        steps=20 if settings.quick else 100,
    )
    return out


def main(argv: list[str] | None = None) -> int:
    """Run the benchmark, print a table and optionally write JSON."""
    ap = argparse.ArgumentParser(description=__doc__.splitlines()[0])
    ap.add_argument("--steps", type=int, default=2000, help="env steps per timed repeat")
    ap.add_argument("--repeats", type=int, default=7)
    ap.add_argument("--out", type=Path, default=None, help="write the results here (JSON)")
    ap.add_argument(
        "--vector-out",
        type=Path,
        default=None,
        help="only the reset and 64-copy vector-env comparison, written here (JSON)",
    )
    args = ap.parse_args(argv)
    if args.vector_out is not None:
        doc = run_vector_doc(64, args.steps if args.steps != 2000 else 200, args.repeats, 500)
        for name, v in doc["reset_s"].items():
            print(f"reset {name}: {v * 1e3:.4f} ms")
        for name, v in doc["vector"]["steps_per_s"].items():
            print(f"vector {name}: {v:.0f} env steps/s")
        args.vector_out.parent.mkdir(parents=True, exist_ok=True)
        args.vector_out.write_text(json.dumps(doc, indent=2))
        return 0
    res = run(args.steps, args.repeats)
    print(f"{'period':>6} {'plant µs':>9} {'env µs':>8} {'make() µs':>10} {'overhead µs':>12}")
    for p in res["periods"]:
        m = p["median_s"]
        print(
            f"{p['control_period_steps']:>6} {m['plant'] * 1e6:>9.1f} {m['env'] * 1e6:>8.1f} "
            f"{m['env_wrapped'] * 1e6:>10.1f} {p['overhead_s'] * 1e6:>12.1f}"
        )
    rv = run_reset_and_vector()
    res["reset_and_vector"] = rv
    for name, v in rv["reset_s"].items():
        print(f"reset {name}: {v * 1e3:.3f} ms")
    for name, v in rv["vector"].items():
        print(f"vector {name}: {v:.0f}")
    if args.out is not None:
        args.out.parent.mkdir(parents=True, exist_ok=True)
        args.out.write_text(json.dumps(res, indent=2))
    return 0


if __name__ == "__main__":
    sys.exit(main())
