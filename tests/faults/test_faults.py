"""The fault table (companion/benchmarks/faults/table.py), injected into one real run of sitl_mock
+ the fault proxy + the daemon, each outcome asserted (issue 12, item 4).

One rig flies every case in table order (as few take-offs as the outcomes allow); each case is
judged on the mock's ground truth and the daemon's status and MCAP records
(companion/benchmarks/faults/judge.py). A case whose expected outcome the product does not reach
yet is a strict expected failure with the table's reason: when a fix makes it pass, the XPASS
fails the suite and the table's ``xfail`` text is deleted.

Real time: ``flock /tmp/e2e.lock chrt -f 10 bash scripts/test.sh tests/faults``. The soak cases
(longer variants) run with ``--soak``.
"""

from __future__ import annotations

import json
import subprocess
import sys

import pytest

from companion.benchmarks.faults.judge import OUTCOMES, at_least
from companion.benchmarks.faults.runner import run_cases, summary
from companion.benchmarks.faults.table import BY_NAME, CASES
from companion.procs import REPO

# the module's one rig flies every case in the first test's fixture (~6 min): a hang guard, not a
# speed requirement, above the suite's default pytest-timeout (420 s)
pytestmark = [pytest.mark.e2e, pytest.mark.timeout(1800)]


@pytest.fixture(scope="module")
def measured(tmp_path_factory):
    results, facts = run_cases(None, soak=False, run_dir=tmp_path_factory.mktemp("faults"), say=print)
    print(json.dumps({"facts": facts, "summary": summary(results)}, indent=1, default=str))
    for r in results:
        print(f"{r.fault:<26} {r.outcome:<13} {r.recover_s} {r.records_lost} {r.detail}")
    return {r.fault: r for r in results}, facts


def _cases(soak: bool):
    for case in CASES:
        if case.soak == soak:
            marks = [pytest.mark.xfail(strict=case.xfail_strict, reason=case.xfail)] if case.xfail else []
            yield pytest.param(case.name, marks=marks, id=case.name)


@pytest.mark.parametrize("name", list(_cases(soak=False)))
def test_fault_outcome(measured, name):
    r, case = measured[0][name], BY_NAME[name]
    if case.exact:
        assert r.outcome == case.expected, f"{name}: {r.outcome}, expected exactly {case.expected}: {r.detail}"
    assert at_least(r.outcome, case.expected), f"{name}: {r.outcome}, expected {case.expected} or better: {r.detail}"


def test_every_case_measured_and_the_faults_were_injected(measured):
    """Each case has one result in the JSON shape; the proxy's counters show what it did."""
    results, facts = measured
    assert set(results) == {c.name for c in CASES if not c.soak}
    for r in results.values():
        d = r.public()
        assert {"fault", "outcome", "recover_s", "records_lost"} <= set(d) and d["outcome"] in OUTCOMES, d
        assert d["recover_s"] is None or d["recover_s"] >= 0
    vo, link = facts["proxy"]["vo"], facts["proxy"]["link"]
    assert vo["dropped"] > 0 and vo["rewritten"] > 0 and vo["spoofed"] > 50, vo
    assert link["dropped"] > 0 and link["duplicated"] > 100 and link["reordered"] > 100, link
    sat = results["actuator_saturation"].extra
    assert sat.get("saturated_loops", 0) > 0, f"the payload did not saturate the controller: {sat}"


def test_sigkill_mcap_readable_to_within_a_second(measured):
    """Whatever the outcome table says: the killed daemon's MCAP reads back with the mcap reader
    and ends within 1 s of the kill (the recorder flushes every 0.25 s)."""
    r = measured[0]["daemon_sigkill"]
    assert r.extra.get("mcap_last_record_s") is not None, r.detail
    assert r.extra["mcap_last_record_s"] <= 1.0 and r.records_lost <= 100, r.detail


def test_bench_faults_cli_prints_json_list():
    """`companion bench faults --json --only ...`: the command itself, on a case that needs no flight."""
    p = subprocess.run([sys.executable, "-m", "companion", "bench", "faults", "--json", "--only", "gains_out_of_range"],
                       capture_output=True, text=True, cwd=REPO, timeout=600)
    assert p.returncode == 0, p.stderr[-2000:]
    out = json.loads(p.stdout)
    assert isinstance(out, list) and [r["fault"] for r in out] == ["gains_out_of_range"]
    assert out[0]["outcome"] == "failed_safe" and out[0]["recover_s"] is None, out


@pytest.mark.soak
@pytest.mark.parametrize("name", list(_cases(soak=True)))
def test_soak_fault_outcome(tmp_path, name):
    results, _ = run_cases([name], run_dir=tmp_path, say=print)
    (r,) = [r for r in results if r.fault == name]
    assert at_least(r.outcome, BY_NAME[name].expected), f"{name}: {r.outcome}: {r.detail}"
