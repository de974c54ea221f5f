"""The performance targets of this 2-core machine, checked against a results document.

Each target is (name, what is measured, comparison, limit). A missed target says by how much
and, where the results show it, what bounds the number (the solver's own cost, the loop's
layers, the process start-up).
"""

from __future__ import annotations

from collections.abc import Callable
from typing import Any

from benchmarks.common import RERUN_FIXED

SCENARIOS = ("paper_step", "paper_circle")


def _row(
    target: str, limit: float, measured: float | None, unit: str, kind: str, bound: str = ""
) -> dict[str, Any]:
    """One target row; ``kind`` is "max" (measured <= limit) or "min" (measured >= limit)."""
    if measured is None:
        return {
            "target": target,
            "limit": limit,
            "measured": None,
            "unit": unit,
            "kind": kind,
            "met": None,
            "by": None,
            "bound": bound or "not measured in this run",
        }
    met = measured <= limit if kind == "max" else measured >= limit
    by = None if met else (measured / limit if kind == "max" else limit / measured)
    return {
        "target": target,
        "limit": limit,
        "measured": measured,
        "unit": unit,
        "kind": kind,
        "met": bool(met),
        "by": by,
        "bound": bound,
    }


def _get(d: Any, *keys: Any) -> Any:
    for k in keys:
        if not isinstance(d, dict) or k not in d:
            return None
        d = d[k]
    return d


def _impc_bound(doc: dict[str, Any]) -> str:
    so = _get(doc, "solvers", "solver_only", "daqp (split, n=100 per block)")
    frac = _get(doc, "solvers", "variants", "daqp", "solver_step_fraction")
    if not so or not so.get("steps"):
        return ""
    active = so.get("active_bounds_p50")
    working_set = (
        f", with a median of {active:.0f} of the 200 bounds (both rotors) active on those steps"
        if active is not None
        else ""
    )
    return (
        f"the tail is the steps that call DAQP ({(frac or 0):.0%} of paper_step's): DAQP's "
        f"update+solve p50 {so['solver_p50_us']:.0f} / p99 {so['solver_p99_us']:.0f} µs at "
        f"n = 100 per rotor{working_set}; the rest of such a step p50 "
        f"{so['rest_p50_us']:.0f} / p99 {so['rest_p99_us']:.0f} µs"
    )


def _layers_bound(doc: dict[str, Any], scen: str, key: str) -> str:
    L = _get(doc, "layers", scen)
    if not L:
        return ""
    return (
        f"bare loop {L['bare']['per_step_us']:.1f} µs/step; Plant API "
        f"{L['plant']['per_step_us']:.1f}, run_closed_loop with u = 0 "
        f"{L['loop_zero']['per_step_us']:.1f}, with {key} {L[key]['per_step_us']:.1f} µs/step"
    )


def _max_bound(doc: dict[str, Any], scen: str) -> str:
    """What bounds the IMPC's slowest call: the worst repeat, the GC, the slowest DAQP step."""
    st = _get(doc, "per_step", scen, "impc") or {}
    worst = st.get("worst_max_after_first_us")
    if worst is None:
        return ""
    note = ""
    g = _get(doc, "gc", "off", "impc") if scen == "paper_step" else None
    if g:
        pauses = _get(doc, "gc", "pauses_gc_on") or {}
        n_gc = sum(p.get("count", 0) for p in pauses.values())
        longest = max((p.get("max_us", 0.0) for p in pauses.values()), default=0.0)
        note = (
            f"; with the garbage collector off: {g['max_after_first_us']:.0f} µs (median), "
            f"worst {g['worst_max_after_first_us']:.0f} µs"
            + (
                f"; {n_gc} collections ran in the GC-on runs, the longest {longest:.0f} µs"
                if n_gc
                else "; no collection ran at all in the GC-on runs, so the GC is not it"
            )
        )
    so = _get(doc, "solvers", "solver_only", "daqp (split, n=100 per block)")
    if scen == "paper_step" and so and so.get("worst_step_us") is not None:
        note += (
            f"; the slowest DAQP step of the replays (median of repeats) "
            f"{so['worst_step_us']:.0f} µs, of which DAQP {so['worst_step_solver_us']:.0f} µs "
            f"in {so['worst_step_iterations']:.0f} iterations"
        )
    return (
        f"worst of {st.get('repeats')} repeats {worst:.0f} µs; "
        f"{st.get('total_misses_after_first', 0)} calls over 1 ms in all repeats" + note
    )


def _floor_bound(doc: dict[str, Any], scen: str, limit: float) -> str:
    """What bounds the loop: the least Python closed loop, and the Plant API, against bare."""
    L = _get(doc, "layers", scen)
    if not L:
        return ""
    bare = L["bare"]["per_step_us"]
    text = _layers_bound(doc, scen, "impc")
    if "floor" in L:
        f = L["floor"]
        least = (
            f"the least closed loop a Python loop can run (keep the state, call u = 0, write "
            f"the input, step; no checks, no arrays) is {f['ratio_to_bare']:.2f}× "
            f"({f['per_step_us']:.1f} against {bare:.1f} µs/step)"
        )
        room = limit * bare - f["per_step_us"]
        extra = L["loop_zero"]["per_step_us"] - f["per_step_us"]
        if room <= 0:
            least += ", above the target by itself: the target needs the loop out of Python"
        else:
            least += (
                f", which leaves {room:.2f} µs per step for what run_closed_loop does beyond it "
                f"(the input's and the state's checks, the plant's clipping and bookkeeping, "
                f"the trajectory's columns, the measurement, the compute-time stamps); they "
                f"take {extra:.1f} µs"
            )
        text = least + "; " + text
    return text


def _controller_bound(doc: dict[str, Any], scen: str, key: str) -> str:
    """What bounds a controller's whole run: the loop with u = 0, plus its own calls."""
    L = _get(doc, "layers", scen)
    st = _get(doc, "per_step", scen, key)
    if not L or not st or st.get("mean_us") is None:
        return _layers_bound(doc, scen, key)
    bare = L["bare"]["per_step_us"]
    zero = L["loop_zero"]["ratio_to_bare"]
    own = st["mean_us"] / bare
    rest = L[key]["ratio_to_bare"] - zero - own
    return (
        f"the loop with u = 0 is {zero:.2f}×; the controller's own calls (mean "
        f"{st['mean_us']:.1f} µs) {own:.2f}×; the rest (its telemetry and estimates read "
        f"per call) {rest:.2f}×; " + _layers_bound(doc, scen, key)
    )


def _whole_runs(
    doc: dict[str, Any],
    scen: str,
    limits: tuple[tuple[str, float], ...],
    suffix: str,
    bound: Callable[[dict[str, Any], str, str], str],
) -> list[dict[str, Any]]:
    """The rows "<controller> whole run / bare loop" of ``scen``, one per (key, limit)."""
    L = doc["layers"][scen]
    return [
        _row(
            f"{key} whole run / bare loop ({scen}){suffix}",
            limit,
            L[key]["ratio_to_bare"],
            "×",
            "max",
            bound(doc, scen, key),
        )
        for key, limit in limits
    ]


def _per_step_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the controllers' per-step compute rows."""
    rows: list[dict[str, Any]] = []
    ib = _impc_bound(doc)
    for scen in SCENARIOS:
        st = _get(doc, "per_step", scen, "impc")
        if not st:
            continue
        rows.append(_row(f"IMPC median per step ({scen})", 30, st.get("p50_us"), "µs", "max"))
        # The solver-only replay runs on paper_step, so its bound is stated on that row only.
        bound = ib if scen == "paper_step" else ""
        rows.append(_row(f"IMPC p99 per step ({scen})", 100, st.get("p99_us"), "µs", "max", bound))
        rows.append(
            _row(
                f"IMPC max after the first solve ({scen}), median of repeats",
                1000,
                st.get("max_after_first_us"),
                "µs",
                "max",
                _max_bound(doc, scen),
            )
        )
    for scen in SCENARIOS:
        st = _get(doc, "per_step", scen, "dob_mpc")
        if st:
            rows.append(_row(f"DOB-MPC p99 per step ({scen})", 15, st.get("p99_us"), "µs", "max"))
    return rows


def _peer_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the rows against the peer MPC implementations (cvxpy, do-mpc)."""
    rows: list[dict[str, Any]] = []
    peers = _get(doc, "peers", "results") or []
    window = {r["peer"]: r for r in peers if r.get("sample") == "window"}
    wang = [r for r in peers if "Wang" in r["peer"] and r.get("sample") == "spread"]
    for prefix, limit in (("cvxpy", 100), ("do-mpc", 500)):
        res = [r for r in peers if r["peer"].startswith(prefix) and r.get("sample") == "spread"]
        if not res:
            reason = _get(doc, "peers", "skipped") or "; ".join(
                f"{k}: {v}"
                for k, v in (_get(doc, "peers", "blocked") or {}).items()
                if k.startswith(prefix.split(" ")[0])
            )
            rows.append(_row(f"faster per step than {prefix} (×)", limit, None, "×", "min", reason))
            continue
        # The fastest backend of that peer among those whose answers agree with ours (a fast
        # wrong answer is no yardstick); all of them if none agrees.
        agreeing = [r for r in res if r["agrees"]] or res
        best = min(agreeing, key=lambda r: r["ratio_p50"])
        w = window.get(best["peer"])
        note = f"vs {best['peer']}, median per step on the run-wide sample (chunks over the run)"
        if not best["agrees"]:
            note += f" (its first moves do NOT agree: max {best['max_abs_diff_N']:.1e} N)"
        if w:
            note += (
                f"; on the constrained window ({w['solver_step_fraction_ours']:.0%} DAQP steps) "
                f"{w['ratio_p50']:.0f}×"
            )
        if prefix == "cvxpy" and wang:
            note += "; Wang's model as written by a user: " + ", ".join(
                f"{r['peer']} {r['ratio_p50']:.0f}× ("
                + ("agrees" if r["agrees"] else f"does NOT agree, max {r['max_abs_diff_N']:.1e} N")
                + ")"
                for r in wang
            )
        rows.append(
            _row(f"faster per step than {prefix} (×)", limit, best["ratio_p50"], "×", "min", note)
        )
    return rows


def _layer_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the whole-run, recording-size and rig-plant rows of the layers benchmark."""
    rows: list[dict[str, Any]] = []
    for scen in SCENARIOS:
        L = _get(doc, "layers", scen)
        if not L:
            continue
        rows += _whole_runs(doc, scen, (("dob_mpc", 10), ("impc", 30)), "", _layers_bound)
    L = _get(doc, "layers", "paper_step")
    for key, name in (("impc", "IMPC"), ("dob_mpc", "DOB-MPC")):
        rec, bare = _get(L, f"{key}+record"), _get(L, f"{key}+record_no_plans")
        if not rec or not bare or not rec.get("rrd_bytes") or not bare.get("rrd_bytes"):
            continue
        rows.append(
            _row(
                f"{name} paper_step recording with plans / without (size)",
                2.0,
                rec["rrd_bytes"] / bare["rrd_bytes"],
                "×",
                "max",
                f"{rec['rrd_bytes'] / 2**20:.2f} MiB with the plans at the default "
                f"prediction rate, {bare['rrd_bytes'] / 2**20:.2f} MiB without; the run "
                f"{rec['wall_s']:.3f} s against {bare['wall_s']:.3f} s",
            )
        )
    for scen in SCENARIOS:
        L = _get(doc, "layers", scen)
        if not L or "rig_plant" not in L:
            continue
        rows.append(
            _row(
                f"rig plant per step / trms plant per step ({scen})",
                2.0,
                L["rig_plant"]["wall_s"] / L["plant"]["wall_s"],
                "×",
                "max",
                f"Plant API {L['plant']['per_step_us']:.1f} µs/step on trms, "
                f"{L['rig_plant']['per_step_us']:.1f} on trms_rig",
            )
        )
    return rows


def _e2e_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the end-to-end ``trms run`` wall-time row."""
    rows: list[dict[str, Any]] = []
    e2e = _get(doc, "e2e", "wall_s")
    if e2e:
        w = e2e
        bound = (
            f"trms --version {w['trms --version']:.2f} s, imports of a run "
            f"{w['imports of a run']:.2f} s, --no-record {w['trms run --no-record']:.2f} s"
        )
        rows.append(
            _row(f"`{doc['e2e']['command']}` wall, median", 3.0, w["trms run"], "s", "max", bound)
        )
    return rows


def evaluate(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the targets table rows for a results document."""
    rows = _per_step_rows(doc) + _peer_rows(doc) + _layer_rows(doc)
    rows += rig_rows(doc)
    rows += _e2e_rows(doc)
    rows += raised(doc)
    return rows


RIG_RUN_LIMIT = 2.0
"""A ``trms_rig`` run's wall time over a ``trms`` run's, same length and controller (issue 22)."""


def rig_rows(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the real rig's rows (issues 22 and 23, :mod:`benchmarks.rig`): per scenario and
    rig controller, a whole ``trms_rig`` run against a ``trms`` run of the same length with the
    same controller, and the slowest update against the controller's own control period."""
    rows = []
    for scen, s in (_get(doc, "rig", "scenarios") or {}).items():
        steps = s["steps"]
        for name, c in s["controllers"].items():
            rig, trms = c["trms_rig"], c["trms"]
            per_step = {k: v["wall_s"] / steps * 1e6 for k, v in (("rig", rig), ("trms", trms))}
            own = {k: v["controller_s"] / steps * 1e6 for k, v in (("rig", rig), ("trms", trms))}
            rows.append(
                _row(
                    f"trms_rig run / trms run, same length and controller: {name} ({scen})",
                    RIG_RUN_LIMIT,
                    c["total_ratio"],
                    "×",
                    "max",
                    f"set-up (plant, design) + closed loop, {s['simulated_s']:g} s simulated: "
                    f"{rig['setup_s']:.2f} + {rig['wall_s']:.2f} s on trms_rig against "
                    f"{trms['setup_s']:.2f} + {trms['wall_s']:.2f} s on trms; the closed loop "
                    f"alone {c['wall_ratio']:.2f}× ({per_step['rig']:.1f} against "
                    f"{per_step['trms']:.1f} µs/step, of which the controller's calls "
                    f"{own['rig']:.1f} and {own['trms']:.1f})",
                )
            )
            u, f = rig["updates"], c["period_fraction"]
            rows.append(
                _row(
                    f"{name} slowest update after the first / its control period "
                    f"({scen}, trms_rig), median of repeats",
                    100.0,
                    100.0 * f["max_after_first"],
                    "%",
                    "max",
                    f"{u['n']:.0f} updates, one every {rig['control_period_s'] * 1e3:g} ms: "
                    f"p50 {u['p50_us']:.0f} µs ({f['p50']:.2%} of the period), p99 "
                    f"{u['p99_us']:.0f} µs ({f['p99']:.2%}), worst of {u['repeats']} repeats "
                    f"{u['worst_max_after_first_us']:.0f} µs; "
                    f"{u['total_misses_after_first']} updates over the period in all repeats",
                )
            )
    return rows


RAISED = " (raised)"
"""The suffix of the rows of the raised targets (issue 17), beside the ones they raise."""


def raised(doc: dict[str, Any]) -> list[dict[str, Any]]:
    """Return the rows of the raised targets: the loop near the bare-MuJoCo limit, the tail of
    the IMPC, a CLI that starts at once and sweeps that scale (issue 17)."""
    rows = []
    for scen in SCENARIOS:
        L = _get(doc, "layers", scen)
        if not L:
            continue
        rows.append(
            _row(
                f"run_closed_loop u = 0 / bare loop ({scen}){RAISED}",
                1.5,
                L["loop_zero"]["ratio_to_bare"],
                "×",
                "max",
                _floor_bound(doc, scen, 1.5),
            )
        )
        rows += _whole_runs(doc, scen, (("dob_mpc", 2.0), ("impc", 4.0)), RAISED, _controller_bound)
    st = _get(doc, "per_step", "paper_step", "impc")
    if st:
        rows.append(
            _row(
                f"IMPC p99 per step (paper_step){RAISED}",
                50,
                st.get("p99_us"),
                "µs",
                "max",
                _impc_bound(doc),
            )
        )
        rows.append(
            _row(
                f"IMPC max after the first solve (paper_step), median of repeats{RAISED}",
                400,
                st.get("max_after_first_us"),
                "µs",
                "max",
                _max_bound(doc, "paper_step"),
            )
        )
    w = _get(doc, "e2e", "wall_s")
    if w:
        rows.append(
            _row(
                f"`{doc['e2e']['command']}` wall, median{RAISED}",
                1.5,
                w["trms run"],
                "s",
                "max",
                f"imports of a run {w['imports of a run']:.2f} s, --no-record "
                f"{w['trms run --no-record']:.2f} s"
                + (
                    f"; Rerun's fixed cost alone (a process that imports it, logs one scalar "
                    f"to a file and exits) {w[RERUN_FIXED]:.2f} s"
                    if RERUN_FIXED in w
                    else ""
                ),
            )
        )
        rows.append(_row("`trms --version` wall, median", 0.1, w["trms --version"], "s", "max"))
    rows.append(_sweep_overhead_row(doc))
    return rows


def _sweep_overhead_row(doc: dict[str, Any]) -> dict[str, Any]:
    """Return the raised target of the sweeps' overhead on 2 local workers."""
    ov = _get(doc, "sweeps", "overhead_2_workers")
    bound = (
        "from `python -m benchmarks.bench_sweep` (benchmarks/results/bench_sweep.json, "
        f"{_get(doc, 'sweeps', 'machine', 'commit') or 'unknown commit'}): "
        "the 8-run study on a local cluster, its median wall time"
    )
    two = [m for m in _get(doc, "sweeps", "modes") or [] if m.get("workers") == 2]
    walls = two[0].get("wall_times_s") if two else None
    fastest = _get(doc, "sweeps", "overhead_2_workers_fastest_repeat")
    if walls and fastest is not None:
        bound += (
            f"; on 2 workers the {len(walls)} repeats took {min(walls):.2f}–{max(walls):.2f} s "
            f"(the fastest gives {fastest:.2f}): the client, the scheduler and both workers "
            "share this machine's 2 cores"
        )
    return _row(
        "sweep overhead: wall × workers / the runs' own CPU time, 2 workers",
        1.2,
        ov,
        "×",
        "max",
        bound
        if ov is not None
        else "not in benchmarks/results/bench_sweep.json: run python -m benchmarks.bench_sweep",
    )
