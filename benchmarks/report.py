"""Markdown tables of a results document, written into the generated blocks of the docs.

Every number of ``docs/performance.md`` is inside a block written here; the prose around the
blocks carries none.
"""

from __future__ import annotations

from pathlib import Path
from typing import Any

from tools.docgen import markdown_table, replace_block

COMMAND = "python -m benchmarks.run --out benchmarks/results.json --docs docs/performance.md"


def _f(v: Any, fmt: str = "{:.1f}") -> str:
    return "–" if v is None else fmt.format(v)


def caption(doc: dict[str, Any], peers: bool = False) -> str:
    """Return the one-paragraph machine/versions/command caption printed under each table."""
    e = doc["environment"]
    v = e["versions"]
    names = ["numpy", "scipy", "mujoco", "daqp", "osqp", "rerun"]
    if peers:
        names += ["cvxpy", "clarabel", "do-mpc", "casadi"]
    vers = ", ".join(f"{n} {v.get(n) or 'not installed'}" for n in names)
    la0, la1 = e["load_average_start"][0], e.get("load_average_end", [float("nan")])[0]
    blas = e.get("blas_threads_timed")
    blas_txt = (
        f"BLAS (OpenBLAS {e['blas'][0].get('version')}, {e['blas'][0].get('architecture')}) at "
        f"{blas} thread(s) in the timed sections (default {e.get('blas_threads_default')})"
        if e.get("blas")
        else "BLAS pool size not controlled (threadpoolctl not installed)"
    )
    mode = "quick mode (CI variant, not representative); " if doc.get("quick") else ""
    return (
        f"<sub>{mode}{e['cpu']}, {e['cores']} cores, {e['os']}; 1-min load average "
        f"{la0:.1f} at the start, {la1:.1f} at the end (shared machine); Python {e['python']}, "
        f"{vers}; {blas_txt}; repeats {doc['repeats']} (median); `{e['command']}` at "
        f"{e['commit']}, {e['date']}.</sub>"
    )


def environment_block(doc: dict[str, Any]) -> str:
    e = doc["environment"]
    rows = [
        ("CPU", f"{e['cpu']}, {e['cores']} cores"),
        ("OS", e["os"]),
        ("Python", e["python"]),
        *((k, v or "not installed") for k, v in e["versions"].items()),
        (
            "BLAS pools",
            "; ".join(
                f"{p.get('internal_api')} {p.get('version')} {p.get('architecture')}, "
                f"{p.get('num_threads')} threads"
                for p in e["blas"]
            )
            or "unknown",
        ),
        ("BLAS threads, timed sections", str(e.get("blas_threads_timed"))),
        ("OPENBLAS_* variables", ", ".join(f"{k}={v}" for k, v in e["env"].items())),
        (
            "load average (1, 5, 15 min) at start",
            ", ".join(f"{x:.2f}" for x in e["load_average_start"]),
        ),
        ("load average at end", ", ".join(f"{x:.2f}" for x in e.get("load_average_end", []))),
        ("benchmark wall time", f"{e.get('total_seconds', 0):.0f} s"),
        ("command", f"`{e['command']}`"),
        ("commit, date", f"{e['commit']}, {e['date']}"),
    ]
    return markdown_table(["", ""], rows)


def targets_block(doc: dict[str, Any]) -> str:
    rows = []
    for t in doc["targets"]:
        op = "≤" if t["kind"] == "max" else "≥"
        if t["met"] is None:
            verdict = "not measured"
        elif t["met"]:
            verdict = "met"
        else:
            verdict = f"**missed** by {t['by']:.2f}×"
        meas = _f(t["measured"], "{:.3g}")
        rows.append(
            (
                t["target"],
                f"{op} {t['limit']:g} {t['unit']}",
                f"{meas} {t['unit']}",
                verdict,
                t["bound"],
            )
        )
    return (
        markdown_table(["target", "limit", "measured", "verdict", "what bounds it / notes"], rows)
        + "\n\n"
        + caption(doc, peers=True)
    )


def per_step_block(doc: dict[str, Any]) -> str:
    rows = []
    for scen, ctrls in doc["per_step"].items():
        for key, s in ctrls.items():
            if s.get("n", 0) == 0:
                continue
            rows.append(
                (
                    scen,
                    key,
                    _f(s["n"], "{:.0f}"),
                    _f(s["p50_us"]),
                    _f(s["p90_us"]),
                    _f(s["p99_us"]),
                    _f(s["max_us"], "{:.0f}"),
                    _f(s["first_us"], "{:.0f}"),
                    _f(s["max_after_first_us"], "{:.0f}"),
                    _f(s.get("worst_max_after_first_us"), "{:.0f}"),
                    s.get("total_misses_after_first", 0),
                    _f(s.get("shortcut_fraction"), "{:.1%}") if "shortcut_fraction" in s else "–",
                    _f(s.get("host_matvec_us"), "{:.2f}"),
                )
            )
    head = [
        "scenario",
        "controller",
        "calls",
        "p50 [µs]",
        "p90 [µs]",
        "p99 [µs]",
        "max [µs]",
        "first call [µs]",
        "max after first [µs]",
        "worst max after first [µs]",
        "calls > 1 ms after first (all repeats)",
        "IMPC shortcut steps",
        "host: 100×100 matvec [µs]",
    ]
    h = doc.get("host_speed")
    host = (
        f"The last column times a fixed 100×100 matrix-vector product just before each run "
        f"(median over the repeats): the host's speed at that moment. Over the "
        f"{h['n']} runs of this table it ranged from {h['min_us']:.2f} to {h['max_us']:.2f} µs "
        f"(median {h['median_us']:.2f}), a {h['max_us'] / h['min_us']:.2f}× spread: this "
        "shared machine runs the same code at different speeds from one moment to the next, "
        "and every timing in a row moves with it.\n\n"
        if h
        else ""
    )
    return markdown_table(head, rows) + "\n\n" + host + caption(doc)


def layers_block(doc: dict[str, Any]) -> str:
    labels = {
        "bare": "bare MuJoCo loop (mj_step2/mj_step1, copy sensordata, write ctrl)",
        "floor": "the least closed loop (keep the state, call u = 0, write ctrl, step)",
        "plant": "Plant API loop (measure, step)",
        "rig_plant": "Plant API loop on the rig model (trms_rig, every effect on)",
        "loop_zero": "run_closed_loop, controller u = 0",
        "impc": "run_closed_loop + IMPC",
        "dob_mpc": "run_closed_loop + DOB-MPC",
        "impc+record": "run_closed_loop + IMPC + recording (.rrd)",
        "dob_mpc+record": "run_closed_loop + DOB-MPC + recording (.rrd)",
        "impc+record_no_plans": "the same IMPC recording without the plans",
        "dob_mpc+record_no_plans": "the same DOB-MPC recording without the plans",
    }
    out = []
    for scen, L in doc["layers"].items():
        rows = []
        for key, label in labels.items():
            if key not in L:  # a results file from before that layer existed
                continue
            e = L[key]
            rows.append(
                (
                    label,
                    _f(e["wall_s"], "{:.3f}"),
                    _f(e["cpu_s"], "{:.3f}"),
                    _f(e["per_step_us"]),
                    _f(e["real_time_factor"], "{:.1f}"),
                    _f(e["ratio_to_bare"], "{:.2f}"),
                )
            )
        out.append(
            f"**{scen}** ({L['simulated_s']:g} s simulated, {L['steps']} physics steps, 1 kHz)"
            + "\n\n"
            + markdown_table(
                [
                    "layer",
                    "wall [s]",
                    "CPU [s]",
                    "wall per step [µs]",
                    "real-time factor",
                    "× bare loop",
                ],
                rows,
            )
        )
    return "\n\n".join(out) + "\n\n" + caption(doc)


def solvers_block(doc: dict[str, Any]) -> str:
    s = doc["solvers"]
    rows = []
    for label, v in s["variants"].items():
        a, q = v["all_steps"], v["solver_steps"]
        rows.append(
            (
                label,
                _f(a.get("p50_us")),
                _f(a.get("p90_us")),
                _f(a.get("p99_us")),
                _f(a.get("max_after_first_us"), "{:.0f}"),
                f"{v['solver_step_fraction']:.1%}",
                _f(q.get("p50_us")),
                _f(q.get("p99_us")),
                _f(v["iterations_mean_on_solver_steps"], "{:.1f}"),
                _f(v["iterations_max"], "{:.0f}"),
                v["fallbacks"],
                _f(v["max_abs_diff_vs_daqp_N"], "{:.1e}"),
            )
        )
    head = [
        "variant",
        "p50 [µs]",
        "p90 [µs]",
        "p99 [µs]",
        "max after first [µs]",
        "steps that call the solver",
        "solver steps p50 [µs]",
        "solver steps p99 [µs]",
        "iterations per solver step, mean",
        "iterations, max",
        "fallbacks",
        "max |u − u_DAQP| [N]",
    ]
    cal = s["osqp_calibration"]
    tried = ", ".join(f"eps {t['eps']:g}: {t['max_abs_diff_N']:.1e} N" for t in cal["tried"])
    note = (
        f"OSQP tolerance (eps_abs = eps_rel, polishing on): {cal['eps']:g}, the loosest of those "
        f"tried whose first moves agree with DAQP's to 1e-6 N on every step "
        f"({'agrees' if cal['agrees'] else 'NONE agreed'}; tried {tried})."
    )
    return markdown_table(head, rows) + "\n\n" + note + "\n\n" + caption(doc)


def solver_only_block(doc: dict[str, Any]) -> str:
    rows = []
    for label, v in doc["solvers"]["solver_only"].items():
        if not v.get("steps"):
            rows.append((label, 0, *["–"] * 8))
            continue
        rows.append(
            (
                label,
                _f(v["steps"], "{:.0f}"),
                _f(v["step_p50_us"]),
                _f(v["step_p99_us"]),
                _f(v["solver_p50_us"]),
                _f(v["solver_p99_us"]),
                _f(v["rest_p50_us"]),
                _f(v["rest_p99_us"]),
                f"{v['solver_share_of_time']:.0%}",
                _f(v["solver_us_per_iteration_median"]),
            )
        )
    head = [
        "configuration (DAQP steps only)",
        "steps",
        "step p50 [µs]",
        "step p99 [µs]",
        "DAQP update+solve p50 [µs]",
        "DAQP update+solve p99 [µs]",
        "rest of step p50 [µs]",
        "rest of step p99 [µs]",
        "DAQP share of step time",
        "DAQP µs per iteration (median, call overhead included)",
    ]
    return markdown_table(head, rows) + "\n\n" + caption(doc)


def peers_block(doc: dict[str, Any]) -> str:
    p = doc["peers"]
    if "skipped" in p:
        return f"Peers not run: {p['skipped']}.\n\n" + caption(doc, peers=True)
    rows = []
    for r in p["results"]:
        rows.append(
            (
                r["peer"],
                r["sample"],
                r["steps"],
                f"{r['solver_step_fraction_ours']:.0%}",
                _f(r["ours"]["p50_us"]),
                _f(r["peer_stats"]["p50_us"] / 1000, "{:.2f}"),
                _f(r["peer_stats"]["p99_us"] / 1000, "{:.2f}"),
                _f(r["ratio_p50"], "{:.0f}"),
                _f(r["ratio_mean"], "{:.0f}"),
                _f(r["max_abs_diff_N"], "{:.1e}"),
                "yes" if r["agrees"] else "**no**",
                _f(r.get("first_solve_s", r.get("build_s")), "{:.2f}"),
            )
        )
    head = [
        "peer",
        "sample",
        "steps",
        "our DAQP steps",
        "ours p50 [µs]",
        "peer p50 [ms]",
        "peer p99 [ms]",
        "× ours (p50)",
        "× ours (mean)",
        "max |u − u_ours| [N]",
        "agrees ≤ 1e-6 N",
        "set-up / first solve [s]",
    ]
    lines = [markdown_table(head, rows)]
    smp = p["samples"]
    lines.append(
        "Samples (control-call indices of the reference run): "
        + "; ".join(
            f"{k}: {v['steps']} steps in chunks "
            + ", ".join(f"{a}…{b}" for a, b in v["chunks"])
            + f", each after {v['warmup_per_chunk']} untimed warm-up solves"
            for k, v in smp.items()
        )
        + "."
    )
    seen = set()
    for r in p["results"]:
        if r["peer"] in seen:
            continue
        seen.add(r["peer"])
        trials = "; ".join(
            f"{t['settings']}: {t['max_abs_diff_N']:.1e} N" for t in r.get("calibration", [])
        )
        status = ", ".join(
            f"{x['sample']}: {x.get('statuses') or ('IPOPT failures ' + str(x.get('failures')))}"
            for x in p["results"]
            if x["peer"] == r["peer"]
        )
        lines.append(
            f"{r['peer']}: settings tried, loosest first (max |u − u_ours| over both samples): "
            f"{trials}. Solver outcomes: {status}."
        )
    for name, why in p.get("blocked", {}).items():
        lines.append(f"**Blocked: {name}** — {why}.")
    return "\n\n".join(lines) + "\n\n" + caption(doc, peers=True)


def recording_block(doc: dict[str, Any]) -> str:
    rows = []
    scen = "paper_step"
    L = doc["layers"][scen]
    mem = doc["memory"]
    for key in ("impc", "dob_mpc"):
        plain, rec = L[key], L[f"{key}+record"]
        mp, mr = mem.get(key, {}), mem.get(f"{key}+record", {})
        rows.append(
            (
                key,
                _f(plain["wall_s"], "{:.3f}"),
                _f(rec["wall_s"], "{:.3f}"),
                _f(rec["wall_s"] - plain["wall_s"], "{:+.3f}"),
                _f(plain["cpu_s"], "{:.3f}"),
                _f(rec["cpu_s"], "{:.3f}"),
                _f(rec["cpu_s"] - plain["cpu_s"], "{:+.3f}"),
                _f(mp.get("maxrss_MiB")),
                _f(mr.get("maxrss_MiB")),
                _f(mp.get("growth_MiB")),
                _f(mr.get("growth_MiB")),
                _f(mp.get("tracemalloc_peak_MiB")),
                _f(mr.get("tracemalloc_peak_MiB")),
                _f(rec.get("rrd_bytes", 0) / 2**20, "{:.2f}"),
            )
        )
    head = [
        "controller",
        "wall, no record [s]",
        "wall, record [s]",
        "Δ wall [s]",
        "CPU, no record [s]",
        "CPU, record [s]",
        "Δ CPU [s]",
        "peak RSS, no record [MiB]",
        "peak RSS, record [MiB]",
        "RSS growth in run, no record [MiB]",
        "RSS growth in run, record [MiB]",
        "Python heap peak, no record [MiB]",
        "Python heap peak, record [MiB]",
        ".rrd [MiB]",
    ]
    return markdown_table(head, rows) + "\n\n" + caption(doc)


def predictions_block(doc: dict[str, Any]) -> str:
    rows = []
    for scen, L in doc["layers"].items():
        for key in ("impc", "dob_mpc"):
            rec, bare = L.get(f"{key}+record"), L.get(f"{key}+record_no_plans")
            if not rec or not bare:  # a results file from before that layer existed
                continue
            rows.append(
                (
                    scen,
                    key,
                    _f(bare["wall_s"], "{:.3f}"),
                    _f(rec["wall_s"], "{:.3f}"),
                    _f(rec["wall_s"] / bare["wall_s"], "{:.2f}"),
                    _f(bare.get("rrd_bytes", 0) / 2**20, "{:.2f}"),
                    _f(rec.get("rrd_bytes", 0) / 2**20, "{:.2f}"),
                    _f(rec.get("rrd_bytes", 0) / max(bare.get("rrd_bytes", 0), 1), "{:.2f}"),
                )
            )
    if not rows:
        return "Not measured in this run (a results file from before the plans' layers)."
    head = [
        "scenario",
        "controller",
        "wall, no plans [s]",
        "wall, plans [s]",
        "wall ratio",
        ".rrd, no plans [MiB]",
        ".rrd, plans [MiB]",
        "size ratio",
    ]
    return markdown_table(head, rows) + "\n\n" + caption(doc)


def env_block(doc: dict[str, Any]) -> str:
    env = doc.get("env") or {}
    if "periods" not in env:
        return "Not measured in this run: " + str(env.get("skipped") or env.get("error") or "-")
    rows = []
    for p in env["periods"]:
        m = p["median_s"]
        rows.append(
            (
                str(p["control_period_steps"]),
                _f(m["plant"] * 1e6),
                _f(m["env"] * 1e6),
                _f(m["env_wrapped"] * 1e6),
                _f(p["overhead_s"] * 1e6),
                _f(m["env"] / m["plant"], "{:.2f}"),
                _f(m["env_wrapped"] / m["plant"], "{:.2f}"),
            )
        )
    head = [
        "control period [physics steps]",
        "Plant.step + measure [µs]",
        "TRMSEnv.step [µs]",
        "gymnasium.make(...).step [µs]",
        "env overhead [µs]",
        "env / plant",
        "make() / plant",
    ]
    note = f"{env['steps']} env steps per repeat, {env['repeats']} repeats (median)."
    extra = _env_reset_vector(env.get("reset_and_vector"))
    return markdown_table(head, rows) + "\n\n" + note + extra + "\n\n" + caption(doc)


def _env_reset_vector(rv: dict[str, Any] | None) -> str:
    """The reset and vector-env rows of the env section (absent from older results)."""
    if not rv:
        return ""
    r, v = rv["reset_s"], rv["vector"]
    ip = r.get("inverted_pendulum")
    rows = [
        (
            "reset [ms]",
            _f(r["env"] * 1e3, "{:.3f}"),
            _f(r["plant_reset"] * 1e3, "{:.3f}"),
            "-" if ip is None else _f(ip * 1e3, "{:.3f}"),
        ),
        (
            f"sync vector env, {v['num_envs']} copies [env steps/s]",
            _f(v["trms_steps_per_s"], "{:.0f}"),
            "-",
            _f(v.get("inverted_pendulum_steps_per_s"), "{:.0f}"),
        ),
    ]
    if "trms_native_steps_per_s" in v:
        rows.append(
            (
                f"native vector env, {v['num_envs']} copies [env steps/s]",
                _f(v["trms_native_steps_per_s"], "{:.0f}"),
                "-",
                "-",
            )
        )
    head = ["", "TRMSEnv (10 ms step)", "Plant.reset (the model's own)", "InvertedPendulum-v5"]
    return "\n\n" + markdown_table(head, rows)


_VECTOR_NAMES = {
    "trms_native": "TRMS, native (`TRMSVectorEnv`, `make_vec` default)",
    "trms_sync": 'TRMS, `SyncVectorEnv` of single envs (`vectorization_mode="sync"`)',
    "inverted_pendulum": "Gymnasium `InvertedPendulum-v5` (`make_vec`)",
    "half_cheetah": "Gymnasium `HalfCheetah-v5` (`make_vec`)",
    "trms_rollout_floor": "floor: the native env's `mujoco.rollout` call alone (64 × 10 steps)",
}


def vector_env_block(doc: dict[str, Any]) -> str:
    """The native vector env and the env reset against their floors and peers, one run."""
    v = doc.get("vector_env") or {}
    if not v.get("available"):
        return (
            "No vector-env results found; run `python -m benchmarks.bench_env "
            "--vector-out benchmarks/results/bench_env_vector.json`."
        )
    vec, r, mc = v["vector"], v["reset_s"], v.get("machine", {})
    sps = vec["steps_per_s"]
    native = sps.get("trms_native")
    rows = [
        (
            _VECTOR_NAMES.get(n, n),
            _f(x, "{:.0f}"),
            "-" if native is None else _f(native / x, "{:.2f}"),
        )
        for n, x in sps.items()
    ]
    head = [f"{vec['num_envs']} copies", "env steps/s", "native TRMS / this"]
    reset_rows = [
        ("`TRMSEnv.reset()`", _f(r["env"] * 1e3, "{:.4f}"), "-"),
        (
            "`Plant.reset()` (keyframe)",
            _f(r["plant_reset"] * 1e3, "{:.4f}"),
            _f((r["env"] - r["plant_reset"]) * 1e3, "{:.4f}"),
        ),
        (
            "`Plant.reset(x0, seed)` (the env's call)",
            _f(r["plant_reset_x0"] * 1e3, "{:.4f}"),
            _f((r["env"] - r["plant_reset_x0"]) * 1e3, "{:.4f}"),
        ),
    ]
    if "inverted_pendulum" in r:
        reset_rows.append(
            ("`InvertedPendulum-v5` reset", _f(r["inverted_pendulum"] * 1e3, "{:.4f}"), "-")
        )
    la0, la1 = mc.get("load_average_start", [0])[0], mc.get("load_average_end", [0])[0]
    clock = "the calling thread's CPU time" if v.get("reset_clock") else "wall time"
    note = (
        f"<sub>Copied from `{v['path']}` (written by `python -m benchmarks.bench_env "
        f"--vector-out {v['path']}`, one process, every number of both tables in the same run: "
        f"{vec['repeats']} interleaved repeats of {vec['steps']} steps under zero actions, median; "
        f"resets: median of {vec['repeats']} × {v.get('reset_calls', '-')} calls, in "
        f"{clock}), commit "
        f"{mc.get('commit')}, {mc.get('date', '')}; {mc.get('cpu')}, {mc.get('cores')} cores; "
        f"1-min load average {la0:.1f} at the start, {la1:.1f} at the end (shared machine). "
        "The TRMS envs step 10 physics steps per env step (10 ms), InvertedPendulum-v5 2 and "
        "HalfCheetah-v5 5.</sub>"
    )
    return (
        markdown_table(head, rows)
        + "\n\n"
        + markdown_table(["reset", "median [ms]", "TRMSEnv.reset − this [ms]"], reset_rows)
        + "\n\n"
        + note
    )


def profile_block(doc: dict[str, Any]) -> str:
    prof = doc.get("profile") or {}
    if "loops" not in prof:
        return "Not measured in this run: " + str(prof.get("error") or "-")
    out = []
    names = {"loop_zero": "u = 0", "impc": "IMPC", "dob_mpc": "DOB-MPC"}
    for key, p in prof["loops"].items():
        rows: list[tuple[str, ...]] = [
            (
                f"`{r['function']}`",
                str(r["calls"]),
                _f(r["own_s"], "{:.3f}"),
                _f(100 * (r["own_share"] or 0.0), "{:.1f}"),
                _f(r["cumulative_s"], "{:.3f}"),
            )
            for r in p["top"]
        ]
        out.append(
            f"**run_closed_loop, {names.get(key, key)}** (paper_step; {p['total_s']:.2f} s "
            "under cProfile)\n\n"
            + markdown_table(["function", "calls", "own [s]", "own [%]", "cumulative [s]"], rows)
        )
    imp = prof["imports"]
    rows = [(f"`{r['package']}`", _f(r["cumulative_s"], "{:.3f}")) for r in imp["top"]]
    out.append(
        f'**Imports of a run** (`python -X importtime -c "{imp["imports"]}"`, '
        f"{imp['total_s']:.2f} s in all, top-level packages)\n\n"
        + markdown_table(["package", "cumulative import time [s]"], rows)
    )
    return "\n\n".join(out) + "\n\n" + caption(doc)


def scaling_block(doc: dict[str, Any]) -> str:
    s = doc["scaling"]
    rows = []
    for r in s["rows"]:
        ip, dp, mem = r["impc_per_step"], r["dob_per_step"], r["impc_memory"]
        rows.append(
            (
                r["N"],
                r["qp_variables"],
                _f(r["impc_setup_s"] * 1e3, "{:.1f}"),
                _f(ip.get("p50_us")),
                _f(ip.get("p99_us")),
                _f(ip.get("shortcut_fraction"), "{:.0%}"),
                _f(mem.get("tracemalloc_peak_MiB"), "{:.2f}"),
                _f(mem.get("tracemalloc_retained_MiB"), "{:.2f}"),
                _f(mem.get("growth_MiB"), "{:.1f}"),
                _f(r["dob_dp_gains_s"] * 1e3, "{:.2f}"),
                _f(r["dob_setup_s"] * 1e3, "{:.1f}"),
                _f(dp.get("p50_us")),
                _f(dp.get("p99_us")),
            )
        )
    head = [
        "N",
        "QP variables",
        "IMPC set-up [ms]",
        "IMPC p50 [µs]",
        "IMPC p99 [µs]",
        "IMPC shortcut steps",
        "IMPC build heap peak [MiB]",
        "IMPC retained heap [MiB]",
        "IMPC build RSS growth [MiB]",
        "DOB-MPC dp_gains [ms]",
        "DOB-MPC set-up [ms]",
        "DOB-MPC p50 [µs]",
        "DOB-MPC p99 [µs]",
    ]
    note = (
        f"Per-step times on the first {s['segment_s']:g} s of {s['scenario']} "
        "(closed loop, real plant)."
    )
    return markdown_table(head, rows) + "\n\n" + note + "\n\n" + caption(doc)


def e2e_block(doc: dict[str, Any]) -> str:
    e = doc["e2e"]
    rows = [
        (f"`{k}`", _f(v, "{:.2f}"), ", ".join(f"{x:.2f}" for x in e["wall_runs_s"][k]))
        for k, v in e["wall_s"].items()
    ]
    note = f"Outputs of one run: {', '.join(e['outputs'])}. Command timed: `{e['command']}`."
    return (
        markdown_table(["process", f"wall, median of {e['repeats']} [s]", "each run [s]"], rows)
        + "\n\n"
        + note
        + "\n\n"
        + caption(doc)
    )


def blas_block(doc: dict[str, Any]) -> str:
    b = doc["blas_threads"]
    if "skipped" in b:
        return f"Not measured: {b['skipped']}.\n\n" + caption(doc)
    rows = []
    for key in ("impc", "dob_mpc"):
        for label, n in (("1", "1"), ("default", str(b["default_threads"]))):
            s = b[label][key]
            rows.append(
                (
                    key,
                    n,
                    _f(s["p50_us"]),
                    _f(s["p99_us"]),
                    _f(s["max_after_first_us"], "{:.0f}"),
                    _f(s.get("worst_max_after_first_us"), "{:.0f}"),
                    s.get("total_misses_after_first", 0),
                    _f(s["wall_s"], "{:.3f}"),
                )
            )
    head = [
        "controller",
        "BLAS threads",
        "p50 [µs]",
        "p99 [µs]",
        "max after first [µs]",
        "worst max after first [µs]",
        "calls > 1 ms (all repeats)",
        "whole run wall [s]",
    ]
    return markdown_table(head, rows) + "\n\n" + caption(doc)


def gc_block(doc: dict[str, Any]) -> str:
    g = doc.get("gc", {})
    if "on" not in g:
        return f"Not measured: {g.get('error', 'no data')}.\n\n" + caption(doc)
    rows = []
    for key in ("impc", "dob_mpc"):
        for mode in ("on", "off"):
            s = g[mode][key]
            rows.append(
                (key, mode, _f(s["p50_us"]), _f(s["p99_us"]), _f(s["max_after_first_us"], "{:.0f}"),
                 _f(s.get("worst_max_after_first_us"), "{:.0f}"),
                 s.get("total_misses_after_first", 0), _f(s["wall_s"], "{:.3f}"))
            )  # fmt: skip
    head = ["controller", "garbage collector", "p50 [µs]", "p99 [µs]", "max after first [µs]",
            "worst max after first [µs]", "calls > 1 ms (all repeats)", "run wall [s]"]  # fmt: skip
    p = g["pauses_gc_on"]
    pauses = "; ".join(
        f"generation {i}: {p[f'gen{i}']['count']} collections, longest "
        f"{p[f'gen{i}']['max_us']:.0f} µs, {p[f'gen{i}']['total_ms']:.1f} ms in all"
        for i in range(3)
    )
    return (
        markdown_table(head, rows)
        + f"\n\nCollections during the runs with the collector on (set-up included): {pauses}."
        + "\n\n"
        + caption(doc)
    )


def rig_block(doc: dict[str, Any]) -> str:
    """The real rig's table: each rig controller's updates at its control period on
    ``trms_rig``, and its runs on ``trms_rig`` against ``trms`` (:mod:`benchmarks.rig`)."""
    r = doc.get("rig") or {}
    if "scenarios" not in r:
        why = r.get("error") or "a results file from before the rig section; run `make bench`"
        return f"Not measured in this run ({why}).\n\n" + caption(doc)
    rows = []
    for scen, s in r["scenarios"].items():
        for name, c in s["controllers"].items():
            rig, trms, f = c["trms_rig"], c["trms"], c["period_fraction"]
            u = rig["updates"]
            rows.append(
                (
                    scen,
                    name,
                    _f(rig["control_period_s"] * 1e3, "{:g}"),
                    _f(u["n"], "{:.0f}"),
                    _f(u["p50_us"]),
                    _f(u["p99_us"]),
                    _f(u["first_us"], "{:.0f}"),
                    _f(u["max_after_first_us"], "{:.0f}"),
                    _f(100 * f["p50"], "{:.3f}"),
                    _f(100 * f["p99"], "{:.3f}"),
                    _f(100 * f["max_after_first"], "{:.2f}"),
                    _f(rig["setup_s"], "{:.3f}"),
                    _f(trms["setup_s"], "{:.3f}"),
                    _f(rig["wall_s"], "{:.3f}"),
                    _f(trms["wall_s"], "{:.3f}"),
                    _f(c["wall_ratio"], "{:.2f}"),
                    _f(c["total_ratio"], "{:.2f}"),
                )
            )
    head = [
        "scenario",
        "controller",
        "control period [ms]",
        "updates",
        "update p50 [µs]",
        "update p99 [µs]",
        "first update [µs]",
        "update max after first [µs]",
        "p50 / period [%]",
        "p99 / period [%]",
        "max after first / period [%]",
        "set-up, trms_rig [s]",
        "set-up, trms [s]",
        "closed loop, trms_rig [s]",
        "closed loop, trms [s]",
        "loop: trms_rig / trms",
        "whole run: trms_rig / trms",
    ]
    lengths = "; ".join(
        f"{scen}: {s['simulated_s']:g} s simulated, {s['steps']} physics steps"
        for scen, s in r["scenarios"].items()
    )
    return markdown_table(head, rows) + f"\n\n{lengths}.\n\n" + caption(doc)


def sweeps_block(doc: dict[str, Any]) -> str:
    s = doc["sweeps"]
    if not s.get("available"):
        return "No sweep benchmark results found; run `python -m benchmarks.bench_sweep`."
    rows = [
        (
            "in-process" if m["workers"] == 0 else f"{m['workers']} Dask worker(s)",
            _f(m["runs_per_s"], "{:.2f}"),
            _f(m["median_s"], "{:.2f}"),
        )
        for m in s["modes"]
    ]
    mc = s.get("machine", {})
    return (
        markdown_table(["mode", "runs/s", f"{s['study'].get('runs')} runs, median wall [s]"], rows)
        + "\n\n"
        + f"<sub>Copied from `{s['path']}` (written by `python -m benchmarks.bench_sweep`, "
        f"a separate process and time, commit {mc.get('commit')}; {mc.get('cpu')}, "
        f"{mc.get('cores')} cores). Study: {s['study'].get('scenario')}, "
        f"{s['study'].get('varied')}. Details and the 10,000-run estimate: "
        "[sweeps.md](sweeps.md#throughput).</sub>"
    )


def batch_block(doc: dict[str, Any]) -> str:
    b = doc.get("batch") or {}
    if not b.get("available"):
        return "No batch benchmark results found; run `python -m benchmarks.bench_batch`."
    targets = b.get("targets") or {"dob_mpc": 1.5, "impc": 3.0}
    rows = []
    for ctrl, c in b["controllers"].items():
        target = targets.get(ctrl)
        met = "—" if target is None else ("met" if c["ratio"] <= target else "not met")
        cpu = c.get("cpu_ratio")
        rows.append(
            (
                ctrl,
                _f(min(c["batched_s"]), "{:.1f}"),
                _f(min(c["floor_s"]), "{:.1f}"),
                _f(c["ratio"], "{:.2f}"),
                "—" if target is None else f"≤ {target:g}×, {met}",
                "—" if cpu is None else _f(cpu, "{:.2f}"),
                str(c["diverged"]),
            )
        )
    mc = b.get("machine", {})
    load = (
        f"1-min load average {mc.get('loadavg_start')} at the start, "
        f"{mc.get('loadavg_end')} at the end"
    )
    return (
        markdown_table(
            [
                "controller",
                "batched wall [s]",
                "floor wall [s]",
                "wall ratio",
                "target",
                "CPU ratio",
                "not ok",
            ],
            rows,
        )  # fmt: skip
        + "\n\n"
        + f"<sub>Copied from `{b['path']}` (written by `python -m benchmarks.bench_batch`, a "
        f"separate process and time: commit {mc.get('commit')}, {mc.get('utc')} UTC, "
        f"{mc.get('cores')} cores, {load}; mujoco {mc.get('mujoco')}). {b['runs']} gust_hold "
        f"runs of {b['duration_s']:g} s per controller (the gust_rejection study's draws), in "
        f"lockstep batches of {b['batch']} on {b['threads']} threads (mode {b['mode']}), "
        "built, run and reduced to their metrics as a sweep keeps them; the floor is "
        "`mujoco.rollout` stepping the same plants for the same time with u = 0 on the same "
        "threads, in the same process, interleaved. Wall ratio: the best batched wall over "
        "the best floor wall; CPU ratio: the same with the process CPU time.</sub>"
    )


def _per_step_findings(doc: dict[str, Any]) -> list[str]:
    """Return one sentence per scenario on the controllers' per-step cost and whole-run ratio."""
    out = []
    ps, L = doc["per_step"], doc["layers"]
    for scen in ps:
        i, d = ps[scen].get("impc", {}), ps[scen].get("dob_mpc", {})
        if i.get("n"):
            out.append(
                f"{scen}: the IMPC takes {i['p50_us']:.1f} µs per step at the median and "
                f"{i['p99_us']:.0f} µs at p99; {i.get('shortcut_fraction', 0):.0%} of its steps "
                f"need no solver call. The DOB-MPC: {d.get('p50_us', 0):.1f} / "
                f"{d.get('p99_us', 0):.1f} µs. A whole run costs "
                f"{L[scen]['impc']['ratio_to_bare']:.1f}× (IMPC) and "
                f"{L[scen]['dob_mpc']['ratio_to_bare']:.1f}× (DOB-MPC) the bare MuJoCo "
                f"loop, {L[scen]['impc']['real_time_factor']:.0f}× and "
                f"{L[scen]['dob_mpc']['real_time_factor']:.0f}× faster than real time."
            )
    return out


def findings_block(doc: dict[str, Any]) -> str:
    """Return the headline facts of the run as sentences (every number from the results)."""
    out = _per_step_findings(doc)
    L = doc["layers"]
    v = doc["solvers"]["variants"]
    so = doc["solvers"]["solver_only"].get("daqp (split, n=100 per block)", {})
    if "daqp" in v and "osqp" in v and v["daqp"]["solver_steps"].get("p50_us"):
        ratio = v["osqp"]["solver_steps"]["p50_us"] / v["daqp"]["solver_steps"]["p50_us"]
        out.append(
            f"On the steps that call a solver, OSQP (at the tolerance that matches DAQP's first "
            f"moves) takes {ratio:.0f}× DAQP's time at the median "
            f"({v['osqp']['solver_steps']['p50_us']:.0f} vs "
            f"{v['daqp']['solver_steps']['p50_us']:.0f} µs) and falls back on "
            f"{v['osqp']['fallbacks']} steps (section 3 has what the shortcut and the split "
            "save)."
        )
    if so.get("steps"):
        out.append(
            f"On a DAQP step, DAQP itself accounts for {so['solver_share_of_time']:.0%} of the "
            f"time (p50 {so['solver_p50_us']:.0f} µs); the rest of the step "
            f"(p50 {so['rest_p50_us']:.0f} µs, p99 {so['rest_p99_us']:.0f} µs) is the IMPC's own "
            "Python and numpy around the solver."
        )
    peers = doc["peers"].get("results", [])
    for r in peers:
        if r.get("sample") != "spread":
            continue
        agree = "agree" if r["agrees"] else "do NOT agree"
        out.append(
            f"{r['peer']}: {r['peer_stats']['p50_us'] / 1000:.2f} ms per step at the median, "
            f"{r['ratio_p50']:.0f}× ours on the same steps; first moves {agree} with ours "
            f"(max difference {r['max_abs_diff_N']:.1e} N)."
        )
    rec = L.get("paper_step", {})
    if "impc+record" in rec:
        dw = {k: rec[f"{k}+record"]["wall_s"] - rec[k]["wall_s"] for k in ("impc", "dob_mpc")}
        dc = {k: rec[f"{k}+record"]["cpu_s"] - rec[k]["cpu_s"] for k in ("impc", "dob_mpc")}
        out.append(
            "Recording the step scenario changes a run's wall time by "
            f"{dw['impc']:+.2f} s (IMPC) and {dw['dob_mpc']:+.2f} s (DOB-MPC), its CPU time by "
            f"{dc['impc']:+.2f} s and {dc['dob_mpc']:+.2f} s (medians of the repeats)."
        )
    b = doc.get("blas_threads", {})
    if "1" in b:
        i1, i2 = b["1"]["impc"], b["default"]["impc"]
        out.append(
            f"BLAS at 1 thread vs {b['default_threads']}: IMPC p50 {i1['p50_us']:.1f} vs "
            f"{i2['p50_us']:.1f} µs, p99 {i1['p99_us']:.0f} vs {i2['p99_us']:.0f} µs, calls over "
            f"1 ms {i1.get('total_misses_after_first', 0)} vs "
            f"{i2.get('total_misses_after_first', 0)} (all repeats)."
        )
    for scen, s in (doc.get("rig") or {}).get("scenarios", {}).items():
        c = s["controllers"]
        if not c:
            continue
        ratios = [x["total_ratio"] for x in c.values()]
        worst = max(c, key=lambda k: c[k]["period_fraction"]["p99"])
        w = c[worst]
        out.append(
            f"{scen}: a trms_rig run costs {min(ratios):.2f}–{max(ratios):.2f}× a trms run of "
            f"the same length with the same controller ({', '.join(c)}); the costliest update "
            f"at p99 is {worst}'s, {w['trms_rig']['updates']['p99_us']:.0f} µs, "
            f"{w['period_fraction']['p99']:.2%} of its "
            f"{w['trms_rig']['control_period_s'] * 1e3:g} ms period."
        )
    e = doc.get("e2e", {}).get("wall_s", {})
    if e:
        out.append(
            f"`{doc['e2e']['command']}` takes {e['trms run']:.2f} s, of which "
            f"{e['imports of a run']:.2f} s is importing what a run needs."
        )
    return "**Headlines of this run.**\n\n" + "\n".join(f"- {x}" for x in out)


BLOCKS = {
    "perf-environment": environment_block,
    "perf-targets": targets_block,
    "perf-findings": findings_block,
    "perf-per-step": per_step_block,
    "perf-layers": layers_block,
    "perf-solvers": solvers_block,
    "perf-solver-only": solver_only_block,
    "perf-peers": peers_block,
    "perf-recording": recording_block,
    "perf-predictions": predictions_block,
    "perf-env": env_block,
    "perf-vector-env": vector_env_block,
    "perf-profile": profile_block,
    "perf-scaling": scaling_block,
    "perf-e2e": e2e_block,
    "perf-blas": blas_block,
    "perf-gc": gc_block,
    "perf-sweeps": sweeps_block,
    "perf-batch": batch_block,
    "perf-rig": rig_block,
}


def write_docs(doc: dict[str, Any], path: Path) -> None:
    """Rewrite every generated block of ``path`` from the results document."""
    for name, fn in BLOCKS.items():
        replace_block(path, name, fn(doc), COMMAND)
