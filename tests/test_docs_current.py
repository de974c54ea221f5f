"""Every generated block of the docs is what its generator writes today.

Each marker block ``<!-- BEGIN GENERATED: name (command) -->`` of ``docs/*.md`` is regenerated
here and compared with the committed text, except the blocks whose numbers are measurements of
wall-clock time or Monte Carlo studies of hundreds of runs (:data:`NOT_REGENERATED` says why
each one is left out). ``docs/reproduction.md`` has no marker blocks, it is written whole: its
tables are recomputed from fresh closed-loop runs of the paper scenarios and of the fair
study at the tuned parameters the generator recorded (``docs/data/tuned.json``), not the
figures, and not the compute-time rows, which are wall clock.
"""

from __future__ import annotations

import json
import re
from collections.abc import Callable
from pathlib import Path

import pytest

ROOT = Path(__file__).resolve().parent.parent
DOCS = ROOT / "docs"
BLOCK = re.compile(
    r"<!-- BEGIN GENERATED: (?P<name>[\w-]+) \((?P<cmd>[^)]*)\) -->\n(?P<body>.*?)\n"
    r"<!-- END GENERATED: (?P=name) -->",
    re.S,
)
NOT_REGENERATED = {
    **{
        f"perf-{k}": "benchmark timings (make bench), wall clock on one machine"
        for k in (
            "blas e2e environment findings gc layers peers per-step recording scaling "
            "solver-only solvers sweeps targets predictions env profile rig batch vector-env"
        ).split()
    },
    "sweep-benchmark": "benchmark timings (python -m benchmarks.bench_sweep), wall clock",
    "sweep-batches": "a 600-run study batched and run by run, wall clock "
    "(python -m benchmarks.bench_sweep_batches); tests/test_sweep_batches.py checks the records",
    "robustness-results": "a 400-run Monte Carlo study; tests/test_sweep.py checks its summary",
    "gust-rejection-results": "a Monte Carlo study; tests/test_sweep.py checks the summary code",
    "rotor-lag-results": "the rotor-lag study, 42 rig runs (python -m tools.rotor_lag_study)",
    "thrust-lag-probe": "the same study's pure-lag runs (python -m tools.rotor_lag_study); "
    "tests/test_actuator_model.py checks the lag at which the paper forms diverge",
    "suite-time": "the test suite's own wall time, quiet and under a load "
    "(python -m benchmarks.suite_time)",
    "rig-validation": "the validation's open-loop rig runs, about two minutes "
    "(python -m tools.rig_tables); tests/test_rig_validation.py asserts every row",
    "estimator-accuracy": "a closed-loop rig run and three filter replays, the UKF's the "
    "slowest (python -m tools.estimator_study); tests/test_estimators.py asserts its bounds",
    "estimator-cost": "benchmark timings (python -m benchmarks.estimators), wall clock",
    "impc-rig-chatter": "eight whole rig-step runs of the IMPC, one with a 300-step horizon "
    "(python -m tools.impc_chatter); tests/test_plant_mode.py asserts the mechanism on 8 s",
}
"""Blocks not regenerated in the test, and why."""


def _blocks() -> dict[tuple[str, str], tuple[str, str]]:
    out = {}
    for path in sorted(DOCS.glob("*.md")):
        for m in BLOCK.finditer(path.read_text()):
            out[(path.name, m["name"])] = (m["cmd"], m["body"])
    return out


def _regenerators() -> dict[tuple[str, str], Callable[[], str]]:
    from tools import controller_tables, model_tables, rig_tables, rig_tuning, schema_table

    regen: dict[tuple[str, str], Callable[[], str]] = {
        ("experiments.md", "schema"): schema_table.schema_markdown,
        ("model.md", "linearisation"): model_tables.linearisation_block,
        ("model.md", "disturbance-truth"): model_tables.disturbance_truth_block,
        ("model.md", "rig-parameters"): rig_tables.parameter_table,
        ("model.md", "rig-linearisation"): rig_tables.linearisation_block,
        ("model.md", "rig-simulink"): rig_tables.simulink_block,
    }
    # The rig tunes' block is rendered from their committed record (the tunes and the runs
    # behind it are minutes of CPU: python -m tools.rig_tuning).
    regen[("tuning.md", "rig-tuning-results")] = lambda: rig_tuning.render(
        json.loads(rig_tuning.RECORD.read_text())
    )
    for path, name, content in controller_tables.blocks():
        regen[(Path(path).name, name)] = lambda c=content: c
    return regen


def test_every_generated_block_has_a_regenerator_or_a_reason():
    found = _blocks()
    regen = _regenerators()
    assert len(found) >= len(regen)  # the blocks exist at all
    orphans = [k for k in found if k not in regen and k[1] not in NOT_REGENERATED]
    assert not orphans, f"generated blocks nobody regenerates here: {orphans}"
    missing = [k for k in regen if k not in found]
    assert not missing, f"a generator writes a block the docs do not have: {missing}"


@pytest.mark.parametrize(
    "key",
    [
        ("experiments.md", "schema"),
        ("model.md", "linearisation"),
        ("model.md", "disturbance-truth"),
        ("model.md", "rig-parameters"),
        ("model.md", "rig-linearisation"),
        ("impc.md", "impc-params"),
        ("impc.md", "impc-telemetry"),
        ("dob_mpc.md", "dob_mpc-params"),
        ("dob_mpc.md", "dob_mpc-telemetry"),
        ("tuning.md", "rig-tuning-results"),
    ],
)
def test_a_generated_block_is_current(key):
    cmd, body = _blocks()[key]
    assert body == _regenerators()[key]().rstrip(), f"{key} is stale: run `{cmd}`"


# ---------------------------------------------------------------- docs/reproduction.md
WALL_CLOCK_ROWS = ("| compute p50", "| compute p99", "| deadline misses")


def _mask(text: str) -> str:
    """Drop what is wall clock: compute-time rows, deadline counts, tune run times."""
    lines = [ln for ln in text.splitlines() if not ln.startswith(WALL_CLOCK_ROWS)]
    text = "\n".join(lines)
    text = re.sub(r"IMPC calls over T_s: \d+ of \d+", "IMPC calls over T_s: …", text)
    return re.sub(r"\(trial run time: [^:]*\):", "(trial run time …):", text)


def _section(text: str, heading: str) -> str:
    """Return the text under ``heading`` (a whole line) up to the next heading of its level."""
    level = heading.split(" ")[0]
    start = text.index(f"\n{heading}\n")
    rest = text[start + len(heading) + 2 :]
    nxt = re.search(rf"\n#{{1,{len(level)}}} ", rest)
    return rest[: nxt.start()] if nxt else rest


def _tables(text: str) -> list[str]:
    return [ln for ln in text.splitlines() if ln.startswith("|")]


@pytest.fixture(scope="module")
def regenerated(tmp_path_factory):
    """The paper scenarios and the fair study, run afresh at the recorded tuned parameters."""
    from tests.support.shared_runs import paper_results
    from tools.reproduction import document as doc
    from tools.reproduction.study import load_tuned, matched_speed_r

    out = tmp_path_factory.mktemp("reproduction")
    # The paper runs are made once per session: tests/test_regression.py reads them too.
    results = paper_results(tmp_path_factory)
    tuned = load_tuned()
    study = doc.run_study(results, tuned, matched_speed_r(log=lambda _: None), out, log=print)
    return results, study


def test_the_reproduction_pages_paper_tables_verdicts_and_fair_study_are_current(regenerated):
    from tools.reproduction import document as doc

    results, study = regenerated
    page = (DOCS / "reproduction.md").read_text()
    step, circle = results["paper_step"], results["paper_circle"]
    # The paper scenarios' metric tables and the d table, wall clock masked.
    assert _mask("\n".join(_tables(_section(page, "### Scenario 1: steps (Fig. 2, Fig. 3)")))) == (
        _mask(doc._metrics_table(step, doc.CONTROLLERS))
    )
    circle_tables = _tables(_section(page, "### Scenario 2: circle (Fig. 4, Fig. 5)"))
    metrics = _tables(doc._metrics_table(circle, doc.CONTROLLERS))
    v2, d_table = doc.verdict_claim2(results)
    assert _mask("\n".join(circle_tables)) == _mask("\n".join(metrics + _tables(d_table)))
    # The three verdicts, evidence included.
    for v in (doc.verdict_claim1(step), v2, doc.verdict_claim3(circle)):
        assert doc._verdict_md(v) in page, f"claim {v.claim}'s verdict is stale"
    # The fair study: the verdicts at every weight set, the tunes, the runs behind them.
    section = _section(page, "## The fair comparison: the same claims at other weights")
    fair, _, rig = section.partition("\n### The real rig: the controllers that fly it\n")
    assert _mask(fair.strip()) == _mask(doc.fair_study_section(study).split("\n", 2)[2].strip())
    # The plant-mode rig runs' metric tables (their figures are not compared).
    rig_runs = [sr for _, plant, pair, _, form in study["runs"] if form == "plant" for sr in pair]
    assert rig_runs, "the study has no plant-mode rig runs"
    fresh_rig = [doc._metrics_table(sr, ["impc", "dob_mpc", "lqi"]) for sr in rig_runs]
    assert _mask("\n".join(_tables(rig))) == _mask("\n".join(fresh_rig))
    # The summary's verdict columns (the beyond-the-paper rows need those runs: left out).
    summary = _tables(page.split("## Setup")[0])
    fresh = _tables(
        doc._summary_table(doc.verdict_claim1(step), v2, doc.verdict_claim3(circle), results, study)
    )
    assert summary[:5] == fresh[:5]
