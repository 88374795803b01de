"""python -m cefsim.warm: the campaigns that fill numba's kernel cache."""

from __future__ import annotations

from cefsim import warm
from cefsim.cost import ACCELERATORS


def test_warm_specs_cover_every_accelerator_mode_and_fault_model():
    specs = list(warm.warm_specs())
    seen = {(s.accelerator, s.mode, s.fault_model.kind) for s in specs}
    for acc in ACCELERATORS:
        assert {(acc, "cef-aware", "mcu"), (acc, "exhaustive", "mcu"), (acc, "uniform", "single")} <= seen
    assert {s.fault_model.interleave for s in specs if s.fault_model.kind == "mcu"} == {1, 2}
    assert (specs[0].fault_model.kind, specs[0].accelerator) == ("mcu", "A2")  # the longest compile first


def test_warm_runs_every_campaign_and_prints_one_line_each(capsys, tmp_path):
    """One printed line per campaign and a total; with ``--progress`` the same campaigns
    appended to the file as they finish, then ``done`` (tests/conftest.py waits on it)."""
    progress = tmp_path / "warm.progress"
    assert warm.main(["--progress", str(progress)]) == 0
    lines = capsys.readouterr().out.splitlines()
    specs = list(warm.warm_specs())
    assert len(lines) == len(specs) + 1
    assert lines[-1].startswith("kernels cached in")
    done = progress.read_text().splitlines()
    assert done[0] == "A2 cef-aware mcu 2" and done[-1] == "done"
    assert done[:-1] == [f"{s.accelerator} {s.mode} {s.fault_model.kind} {s.fault_model.interleave}" for s in specs]
