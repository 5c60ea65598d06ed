"""The judge reads the ground truth's history, not only its latest sample: a PX4 failsafe Land inside the
fault's window that the returning link ended before the judge looked is still seen (link_silence_3s was
judged 'failed safe' or 'strayed' depending on whether one 20 Hz sample caught the Land)."""

from __future__ import annotations

from companion.benchmarks.faults.judge import failsafe_during
from companion.benchmarks.faults.rig import Rig, Sample


def _rig(tmp_path, navs: list[str]) -> Rig:
    rig = Rig(run_dir=tmp_path)
    rig.samples = [Sample(1_000_000_000 + k * 50_000_000, {"nav_state": n}) for k, n in enumerate(navs)]
    return rig


def test_a_land_that_ended_inside_the_fault_window_is_an_interlude(tmp_path):
    rig = _rig(tmp_path, ["Offboard"] * 20 + ["Land"] * 41 + ["Offboard"] * 3)
    text = failsafe_during(rig, 1_000_000_000)
    assert text == "Land from 1.0 s to 3.0 s after the onset, then back in Offboard", text


def test_no_interlude_while_landing_or_never_landed(tmp_path):
    assert failsafe_during(_rig(tmp_path, ["Offboard"] * 20 + ["Land"] * 5), 1_000_000_000) is None  # still landing
    assert failsafe_during(_rig(tmp_path, ["Offboard"] * 30), 1_000_000_000) is None
    assert failsafe_during(_rig(tmp_path, ["Land"] * 5 + ["Offboard"] * 30), 1_300_000_000) is None  # before onset
